/*
 * fmu_loader.c - the native binary of every Python-backed FMU of this project.
 *
 * pythonfmu 0.7.0's export library (shipped in the FMU as
 * binaries/linux64/<model>_pythonfmu.so) runs the FMU's Python slave, but on
 * its own it
 *   - leaves the Python C-API unresolved (a C host fails at dlopen with
 *     "undefined symbol: _Py_NoneStruct" unless libpython was preloaded), and
 *   - corrupts the heap at process exit: the C++ static destructor of its
 *     shared_ptr<PyState> runs among the exit handlers, then the library's
 *     destructor function (run later by _dl_fini) calls
 *     finalizePythonInterpreter() on the destroyed object (use-after-free; the
 *     abort then shows in whatever frees next, often libgfortran's fini).
 *
 * This loader is the FMU's binary (binaries/linux64/<model>.so) and forwards
 * every fmi2 function to the pythonfmu library. On the first fmi2Instantiate:
 *
 *  1. If the process already has a running interpreter (a Python host such as
 *     fmpy or libcosimpy: Py_IsInitialized found with dlsym(RTLD_DEFAULT)),
 *     that interpreter is used and nothing is loaded: never a second libpython.
 *  2. Otherwise it looks for a Python 3.11 that can run the FMU, trying in order
 *       IMPC_FMU_PYTHON (a path, or a name looked up in PATH),
 *       the Python that built the FMU (`executable` in resources/python_runtime.cfg:
 *         a hint, useless and harmless on another machine),
 *       python3.11 on PATH, python3 on PATH,
 *     asking each (resources/python_runtime.py, run without a shell, stdin from
 *     /dev/null, killed after 60 s) for its version, shared libpython, home and
 *     site-packages and whether the FMU's requirements (resources/requirements.txt)
 *     import there. The first that passes is started: its libpython is loaded
 *     with RTLD_GLOBAL (or an already loaded copy is promoted to global scope),
 *     initialised without signal handlers and without the site module, its
 *     site-packages are added with site.addsitedir (so .pth files work, as in a
 *     venv) and the GIL is released. The loader owns that interpreter and never
 *     finalises it (pythonfmu then never initialises or finalises one). When none
 *     passes, one error names every candidate and why it was rejected, the FMU's
 *     requirements and the command that installs them.
 *  3. It loads the pythonfmu library with RTLD_LOCAL, resolves all fmi2
 *     symbols, and registers an exit handler (after that load, so it runs
 *     before the library's static destructors) that calls
 *     finalizePythonInterpreter() once; the library's own late destructor then
 *     finds an empty pointer and does nothing.
 *
 * Every failure is reported through the host's logger (and stderr when the
 * host gave no logger) and fmi2Instantiate returns NULL: the host is never
 * crashed. Messages are passed to the logger as its format string, so every
 * '%' is written '%%'.
 *
 * Build (what `python -m cosim build` runs):
 *   cc -std=c99 -O2 -fPIC -shared -fvisibility=hidden -o <model>.so fmu_loader.c -ldl -lpthread
 * (fmi2_abi.h beside it)
 * C99 + POSIX (dlfcn, pthread, posix_spawn, poll; pipe2 from glibc); Linux. No Python headers needed.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#include "fmi2_abi.h"

extern char **environ;

#define EXPORT FMI2_EXPORT
#define MSG_MAX 8192
#define PATH_MAX_LEN 4096
#define MAX_SITES 16

/* ------------------------------------------------------------------ the forwarded library */
#define FMI2_FUNCTIONS(X)                                                                                      \
    X(fmi2Status, SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]),          \
      (c, on, n, cat))                                                                                           \
    X(fmi2Status, SetupExperiment,                                                                               \
      (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1),                 \
      (c, td, tol, t0, sd, t1))                                                                                  \
    X(fmi2Status, EnterInitializationMode, (fmi2Component c), (c))                                               \
    X(fmi2Status, ExitInitializationMode, (fmi2Component c), (c))                                                \
    X(fmi2Status, Terminate, (fmi2Component c), (c))                                                             \
    X(fmi2Status, Reset, (fmi2Component c), (c))                                                                 \
    X(fmi2Status, GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),             \
      (c, vr, n, v))                                                                                             \
    X(fmi2Status, GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),       \
      (c, vr, n, v))                                                                                             \
    X(fmi2Status, GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),       \
      (c, vr, n, v))                                                                                             \
    X(fmi2Status, GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),        \
      (c, vr, n, v))                                                                                             \
    X(fmi2Status, SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),       \
      (c, vr, n, v))                                                                                             \
    X(fmi2Status, SetInteger,                                                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]), (c, vr, n, v))          \
    X(fmi2Status, SetBoolean,                                                                                    \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]), (c, vr, n, v))          \
    X(fmi2Status, SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),   \
      (c, vr, n, v))                                                                                             \
    X(fmi2Status, GetFMUstate, (fmi2Component c, fmi2FMUstate * s), (c, s))                                      \
    X(fmi2Status, SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))                                        \
    X(fmi2Status, FreeFMUstate, (fmi2Component c, fmi2FMUstate * s), (c, s))                                     \
    X(fmi2Status, SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t * n), (c, s, n))              \
    X(fmi2Status, SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n), (c, s, b, n))    \
    X(fmi2Status, DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate * s),        \
      (c, b, n, s))                                                                                              \
    X(fmi2Status, GetDirectionalDerivative,                                                                      \
      (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference k[], size_t nk,        \
       const fmi2Real dk[], fmi2Real du[]),                                                                      \
      (c, u, nu, k, nk, dk, du))                                                                                 \
    X(fmi2Status, SetRealInputDerivatives,                                                                       \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]),     \
      (c, vr, n, o, v))                                                                                          \
    X(fmi2Status, GetRealOutputDerivatives,                                                                      \
      (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]),           \
      (c, vr, n, o, v))                                                                                          \
    X(fmi2Status, DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noprior), (c, t, h, noprior))    \
    X(fmi2Status, CancelStep, (fmi2Component c), (c))                                                            \
    X(fmi2Status, GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status * v), (c, k, v))               \
    X(fmi2Status, GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real * v), (c, k, v))             \
    X(fmi2Status, GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer * v), (c, k, v))       \
    X(fmi2Status, GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean * v), (c, k, v))       \
    X(fmi2Status, GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String * v), (c, k, v))

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                       fmi2Boolean, fmi2Boolean);
typedef void (*FreeInstanceFn)(fmi2Component);

static struct {
    void *handle;
    InstantiateFn Instantiate;
    FreeInstanceFn FreeInstance;
    void (*finalize)(void);
#define X_FIELD(ret, name, params, args) ret(*name) params;
    FMI2_FUNCTIONS(X_FIELD)
#undef X_FIELD
} real;

static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static int finalized = 0;

/* ------------------------------------------------------------------ logging */
typedef struct {
    const fmi2CallbackFunctions *cb;
    const char *instance;
    int logging_on; /* the host's loggingOn: informational messages only then */
} Log;

/* Called only under load_lock (from fmi2Instantiate): the buffers can be static. */
static void log_msg(const Log *log, fmi2Status status, const char *category, const char *fmt, ...) {
    static char raw[MSG_MAX], esc[2 * MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(raw, sizeof raw, fmt, ap);
    va_end(ap);
    fmi2_escape_percent(raw, esc, sizeof esc);
    if (log->cb && log->cb->logger)
        log->cb->logger(log->cb->componentEnvironment, log->instance ? log->instance : "?", status, category, esc);
    else
        fprintf(stderr, "[fmu_loader] %s: %s\n", log->instance ? log->instance : "?", raw);
}

#define log_error(log, ...) log_msg(log, fmi2Error, "logStatusError", __VA_ARGS__)

/* ------------------------------------------------------------------ paths */
static int is_file(const char *p) {
    struct stat st;
    return stat(p, &st) == 0 && S_ISREG(st.st_mode);
}

static int self_dir(char *out, size_t n) {
    Dl_info info;
    if (!dladdr((void *)&self_dir, &info) || !info.dli_fname) return -1;
    snprintf(out, n, "%s", info.dli_fname);
    char *slash = strrchr(out, '/');
    if (!slash) return -1;
    *slash = '\0';
    return 0;
}

/* The pythonfmu library beside this one: <dir>/<stem>_pythonfmu.so */
static int real_library_path(char *out, size_t n) {
    Dl_info info;
    if (!dladdr((void *)&real_library_path, &info) || !info.dli_fname) return -1;
    const char *base = strrchr(info.dli_fname, '/');
    base = base ? base + 1 : info.dli_fname;
    size_t stem = strlen(base);
    if (stem > 3 && strcmp(base + stem - 3, ".so") == 0) stem -= 3;
    char dir[PATH_MAX_LEN];
    if (self_dir(dir, sizeof dir) != 0) return -1;
    return snprintf(out, n, "%s/%.*s_pythonfmu.so", dir, (int)stem, base) >= (int)n ? -1 : 0;
}

static int hexval(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* fmuResourceLocation (file:// URI, percent-encoded) -> path; else <binary dir>/../../resources */
static int resources_dir(const char *location, char *out, size_t n) {
    if (location && strncmp(location, "file:", 5) == 0) {
        const char *p = location + 5;
        if (strncmp(p, "///", 3) == 0) p += 2;
        else if (strncmp(p, "//localhost/", 12) == 0) p += 11;
        size_t j = 0;
        for (; *p && j + 1 < n; p++) {
            if (*p == '%' && hexval(p[1]) >= 0 && hexval(p[2]) >= 0) {
                out[j++] = (char)(hexval(p[1]) * 16 + hexval(p[2]));
                p += 2;
            } else {
                out[j++] = *p;
            }
        }
        out[j] = '\0';
        while (j > 1 && out[j - 1] == '/') out[--j] = '\0';
        return 0;
    }
    char dir[PATH_MAX_LEN];
    if (self_dir(dir, sizeof dir) != 0) return -1;
    return snprintf(out, n, "%s/../../resources", dir) >= (int)n ? -1 : 0;
}

/* ------------------------------------------------------------------ a Python's description */
#define REQUIRED_VERSION "3.11" /* pythonfmu's library and the FMU's code are built and tested on it */
#define MAX_REQS 16
#define REQ_MAX 512
#define NCAND 4
#define WHY_MAX 1536
#ifndef PROBE_TIMEOUT_S
#define PROBE_TIMEOUT_S 60 /* seconds a candidate has to answer (a test compiles it shorter) */
#endif

/* What resources/python_runtime.py prints for a candidate (or the build's hint reads, in part). */
typedef struct {
    char version[16];
    char executable[PATH_MAX_LEN];
    char libpython[PATH_MAX_LEN];
    char home[PATH_MAX_LEN];
    char site[MAX_SITES][PATH_MAX_LEN];
    int nsite;
    char missing[MAX_REQS][REQ_MAX];     /* "NAME REASON": a requirement that does not import */
    int nmissing;
    char requirement[MAX_REQS][REQ_MAX]; /* the hint only: "numpy==1.26.4", the build's versions */
    int nreq;
} PyRuntime;

/* key=value lines; '#' comments; site, missing and requirement may repeat */
static void parse_runtime(const char *text, PyRuntime *rt) {
    memset(rt, 0, sizeof *rt);
    const char *line = text;
    while (line && *line) {
        const char *end = strchr(line, '\n');
        size_t len = end ? (size_t)(end - line) : strlen(line);
        if (len && line[len - 1] == '\r') len--; /* a hint edited on Windows */
        const char *eq = memchr(line, '=', len);
        if (line[0] != '#' && eq) {
            size_t klen = (size_t)(eq - line), vlen = len - klen - 1;
            char *dst = NULL;
            size_t cap = 0;
#define KEY(k) (klen == sizeof k - 1 && !strncmp(line, k, klen))
            if (KEY("version")) dst = rt->version, cap = sizeof rt->version;
            else if (KEY("executable")) dst = rt->executable, cap = sizeof rt->executable;
            else if (KEY("libpython")) dst = rt->libpython, cap = sizeof rt->libpython;
            else if (KEY("home")) dst = rt->home, cap = sizeof rt->home;
            else if (KEY("site") && rt->nsite < MAX_SITES) dst = rt->site[rt->nsite++], cap = PATH_MAX_LEN;
            else if (KEY("missing") && rt->nmissing < MAX_REQS) dst = rt->missing[rt->nmissing++], cap = REQ_MAX;
            else if (KEY("requirement") && rt->nreq < MAX_REQS) dst = rt->requirement[rt->nreq++], cap = REQ_MAX;
#undef KEY
            if (dst) snprintf(dst, cap, "%.*s", (int)vlen, eq + 1);
        }
        line = end ? end + 1 : NULL;
    }
}

static char *read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    char *buf = calloc(1, 65536);
    if (buf && fread(buf, 1, 65535, f) == 0 && ferror(f)) buf[0] = '\0';
    fclose(f);
    return buf;
}

/* The FMU's requirements (resources/requirements.txt), one name per entry, comments and blanks left out. */
static int read_requirements(const char *path, char reqs[][REQ_MAX]) {
    char *text = read_file(path);
    int n = 0;
    for (char *line = text, *end; line && *line && n < MAX_REQS; line = end ? end + 1 : NULL) {
        end = strchr(line, '\n');
        if (end) *end = '\0';
        char *hash = strchr(line, '#');
        if (hash) *hash = '\0';
        while (*line == ' ' || *line == '\t') line++;
        size_t len = strlen(line);
        while (len && (line[len - 1] == ' ' || line[len - 1] == '\t' || line[len - 1] == '\r')) line[--len] = '\0';
        if (len) snprintf(reqs[n++], REQ_MAX, "%s", line);
    }
    free(text);
    return n;
}

/* The build's pinned version of a requirement ("numpy" -> "numpy==1.26.4"), else the name itself. */
static const char *pinned(const PyRuntime *hint, const char *name) {
    size_t n = strcspn(name, " <>=!~[;");
    for (int i = 0; i < hint->nreq; i++)
        if (!strncmp(hint->requirement[i], name, n) && hint->requirement[i][n] == '=') return hint->requirement[i];
    return name;
}

/* ------------------------------------------------------------------ finding candidate Pythons */
/* A bare name is looked up in PATH as execvp does (unset: /bin:/usr/bin); a path is taken as given. */
static int resolve_program(const char *name, char *out, size_t n) {
    if (strchr(name, '/')) {
        snprintf(out, n, "%s", name);
        return 0;
    }
    const char *path = getenv("PATH");
    if (!path) path = "/bin:/usr/bin";
    for (const char *p = path;; p++) {
        const char *colon = strchr(p, ':');
        size_t len = colon ? (size_t)(colon - p) : strlen(p);
        if (len) snprintf(out, n, "%.*s/%s", (int)len, p, name);
        else snprintf(out, n, "./%s", name);
        if (access(out, X_OK) == 0 && is_file(out)) return 0;
        if (!colon) break;
        p = colon;
    }
    out[0] = '\0';
    return -1;
}

/* Two paths start the same Python when they are in one folder (a venv is found from the folder of
   the path run, not of its target) and resolve to one file. */
static int same_python(const char *a, const char *b) {
    if (strcmp(a, b) == 0) return 1;
    const char *sa = strrchr(a, '/'), *sb = strrchr(b, '/');
    if (!sa || !sb || sa - a != sb - b || strncmp(a, b, (size_t)(sa - a)) != 0) return 0;
    char ra[PATH_MAX_LEN], rb[PATH_MAX_LEN];
    return realpath(a, ra) && realpath(b, rb) && strcmp(ra, rb) == 0;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* The last non-empty line of text (for a reason), at most 300 characters. */
static void last_line(const char *text, char *out, size_t n) {
    size_t len = strlen(text);
    while (len && (text[len - 1] == '\n' || text[len - 1] == '\r' || text[len - 1] == ' ')) len--;
    size_t start = len;
    while (start && text[start - 1] != '\n') start--;
    int m = (int)(len - start) > 300 ? 300 : (int)(len - start);
    snprintf(out, n, "%.*s", m, text + start);
}

/* Run `python resources/python_runtime.py resources/requirements.txt` (no shell, stdin from
   /dev/null, stdout and stderr captured, in a process group of its own that is killed after
   PROBE_TIMEOUT_S) and return what it printed;
   NULL with the reason in why. */
static char *ask_python(const char *python, const char *script, const char *reqs, char *why, size_t nwhy) {
    int fd[2];
    if (pipe2(fd, O_CLOEXEC) != 0) {
        snprintf(why, nwhy, "cannot be asked (pipe: %s)", strerror(errno));
        return NULL;
    }
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_addopen(&fa, STDIN_FILENO, "/dev/null", O_RDONLY, 0);
    posix_spawn_file_actions_adddup2(&fa, fd[1], STDOUT_FILENO);
    posix_spawn_file_actions_adddup2(&fa, fd[1], STDERR_FILENO);
    char *argv[] = {(char *)python, (char *)script, (char *)reqs, NULL};
    pid_t pid;
    posix_spawnattr_t attr;
    posix_spawnattr_init(&attr);
    posix_spawnattr_setflags(&attr, POSIX_SPAWN_SETPGROUP); /* pgroup 0: its own, so a timeout kills it all */
    posix_spawnattr_setpgroup(&attr, 0);
    int rc = posix_spawn(&pid, python, &fa, &attr, argv, environ);
    posix_spawnattr_destroy(&attr);
    posix_spawn_file_actions_destroy(&fa);
    close(fd[1]);
    if (rc != 0) {
        close(fd[0]);
        snprintf(why, nwhy, "cannot be run (%s)", strerror(rc));
        return NULL;
    }
    char *buf = calloc(1, 65536);
    size_t got = 0;
    int timed_out = 0;
    double deadline = now_s() + PROBE_TIMEOUT_S;
    while (buf) {
        double left = deadline - now_s();
        if (left <= 0) {
            timed_out = 1;
            break;
        }
        struct pollfd pfd = {fd[0], POLLIN, 0};
        int pr = poll(&pfd, 1, (int)(left * 1000) + 1);
        if (pr < 0 && errno == EINTR) continue;
        if (pr <= 0) continue;
        char sink[4096];
        ssize_t k = got < 65535 ? read(fd[0], buf + got, 65535 - got) : read(fd[0], sink, sizeof sink);
        if (k < 0 && errno == EINTR) continue;
        if (k <= 0) break;
        if (got < 65535) got += (size_t)k;
    }
    close(fd[0]);
    if (timed_out) kill(-pid, SIGKILL); /* the candidate and whatever it started (a shim's child) */
    int status = 0;
    pid_t w;
    do w = waitpid(pid, &status, 0);
    while (w < 0 && errno == EINTR);
    if (!buf) {
        snprintf(why, nwhy, "cannot be asked (out of memory)");
        return NULL;
    }
    char tail[320];
    last_line(buf, tail, sizeof tail);
    if (timed_out) {
        snprintf(why, nwhy, "did not answer within %d s (running resources/python_runtime.py)", PROBE_TIMEOUT_S);
    } else if (w == pid && WIFSIGNALED(status)) {
        snprintf(why, nwhy, "was killed by signal %d running resources/python_runtime.py", WTERMSIG(status));
    } else if (w == pid && WEXITSTATUS(status) != 0) { /* w < 0 (SIGCHLD ignored by the host): judge by output */
        snprintf(why, nwhy, "failed to describe itself (exit status %d running resources/python_runtime.py: %s)",
                 WEXITSTATUS(status), tail);
    } else {
        return buf;
    }
    free(buf);
    return NULL;
}

/* Can the described Python run this FMU? 0 if so; else the reason in why, and *only_missing = 1
   when it is a usable Python 3.11 that only lacks packages. */
static int judge(const PyRuntime *rt, char *why, size_t nwhy, int *only_missing) {
    char probe[2 * PATH_MAX_LEN];
    *only_missing = 0;
    if (!rt->version[0]) {
        snprintf(why, nwhy, "gave no description of itself");
        return -1;
    }
    if (strcmp(rt->version, REQUIRED_VERSION) != 0) {
        snprintf(why, nwhy, "is Python %s; this FMU needs Python %s", rt->version, REQUIRED_VERSION);
        return -1;
    }
    if (!rt->libpython[0] || !is_file(rt->libpython)) {
        snprintf(why, nwhy, "has no shared libpython%s%.1000s (a Python built with --enable-shared has one; "
                 "Debian/Ubuntu: apt install libpython%s)", rt->libpython[0] ? " at " : "", rt->libpython,
                 REQUIRED_VERSION);
        return -1;
    }
    snprintf(probe, sizeof probe, "%s/lib/python%s/encodings/__init__.py", rt->home, rt->version);
    if (!is_file(probe)) {
        snprintf(why, nwhy, "has no standard library (%.1000s missing)", probe);
        return -1;
    }
    if (rt->nmissing) {
        *only_missing = 1;
        size_t w = (size_t)snprintf(why, nwhy, "lacks");
        for (int i = 0; i < rt->nmissing && w < nwhy; i++)
            w += (size_t)snprintf(why + w, nwhy - w, "%s %.*s", i ? "," : "", (int)strcspn(rt->missing[i], " "),
                                  rt->missing[i]);
        for (int i = 0; i < rt->nmissing && w < nwhy; i++) {
            const char *reason = strchr(rt->missing[i], ' ');
            w += (size_t)snprintf(why + w, nwhy - w, "%s%s", i ? "; " : " (", reason ? reason + 1 : "?");
        }
        if (w < nwhy) snprintf(why + w, nwhy - w, ")");
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ starting Python when the host has none */
typedef int (*IntVoidFn)(void);

/* Load and start the judged Python. 0: running. -1: nothing was loaded (try the next candidate).
   -2: its libpython is loaded but Python did not start (no other candidate can be tried). */
static int start_python(const PyRuntime *rt, char *why, size_t nwhy) {
    void *lib = dlopen(rt->libpython, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD); /* loaded locally already? */
    if (!lib) lib = dlopen(rt->libpython, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) {
        snprintf(why, nwhy, "its libpython cannot be loaded: %s", dlerror());
        return -1;
    }
    IntVoidFn is_init = (IntVoidFn)dlsym(lib, "Py_IsInitialized");
    if (is_init && is_init()) return 0;
    wchar_t *(*decode)(const char *, size_t *) = (wchar_t * (*)(const char *, size_t *)) dlsym(lib, "Py_DecodeLocale");
    void (*set_home)(const wchar_t *) = (void (*)(const wchar_t *))dlsym(lib, "Py_SetPythonHome");
    void (*init_ex)(int) = (void (*)(int))dlsym(lib, "Py_InitializeEx");
    int (*run)(const char *) = (int (*)(const char *))dlsym(lib, "PyRun_SimpleString");
    void *(*save_thread)(void) = (void *(*)(void))dlsym(lib, "PyEval_SaveThread");
    int *no_site = (int *)dlsym(lib, "Py_NoSiteFlag");
    if (!decode || !set_home || !init_ex || !run || !save_thread || !no_site || !is_init) {
        snprintf(why, nwhy, "%.1000s lacks a Python C-API function this loader needs", rt->libpython);
        return -2;
    }
    static wchar_t *home_w = NULL; /* Py_SetPythonHome keeps the pointer: never freed */
    home_w = decode(rt->home, NULL);
    if (!home_w) {
        snprintf(why, nwhy, "cannot decode its Python home %.1000s", rt->home);
        return -2;
    }
    set_home(home_w);
    *no_site = 1; /* as in a venv: only the described site-packages, added below */
    init_ex(0);   /* 0: the host keeps its signal handlers */
    if (!is_init()) {
        snprintf(why, nwhy, "Python failed to initialise from %.1000s", rt->home);
        return -2;
    }
    /* site.addsitedir for every described folder (processes .pth files); paths as hex-escaped bytes */
    size_t cap = 256 + (size_t)rt->nsite * 4 * PATH_MAX_LEN;
    char *code = malloc(cap), *w = code;
    if (!code) {
        snprintf(why, nwhy, "out of memory");
        return -2;
    }
    w += sprintf(w, "import os, site, sys\nfor _p in [");
    for (int i = 0; i < rt->nsite; i++) {
        w += sprintf(w, "b'");
        for (const unsigned char *c = (const unsigned char *)rt->site[i]; *c; c++) w += sprintf(w, "\\x%02x", *c);
        w += sprintf(w, "',");
    }
    w += sprintf(w, "]:\n    site.addsitedir(os.fsdecode(_p))\ndel _p\n");
    int rc = run(code);
    free(code);
    save_thread(); /* release the GIL: pythonfmu takes it per call (PyGILState_Ensure) */
    if (rc != 0) {
        snprintf(why, nwhy, "adding its site-packages failed");
        return -2;
    }
    return 0;
}

/* ------------------------------------------------------------------ the search */
typedef struct {
    const char *label;
    char path[PATH_MAX_LEN]; /* the program run; empty when there was none */
    char why[WHY_MAX];       /* why it was rejected */
    int only_missing;        /* a usable Python 3.11 that lacks packages */
    char lacks[REQ_MAX];     /* those packages, space-separated */
} Tried;

static void report_failure(const Tried *tried, int ntried, char reqs[][REQ_MAX], int nreq, const PyRuntime *hint,
                           const Log *log) {
    static char msg[MSG_MAX];
    size_t w = 0;
#define ADD(...) (w += w < sizeof msg ? (size_t)snprintf(msg + w, sizeof msg - w, __VA_ARGS__) : 0)
    ADD("no Python to run this FMU. Tried, in order:");
    for (int i = 0; i < ntried; i++)
        ADD("\n  %d. %s: %s%s%s", i + 1, tried[i].label, tried[i].path, tried[i].path[0] ? ": " : "", tried[i].why);
    ADD("\nThis FMU needs Python %s with a shared libpython and the packages:", REQUIRED_VERSION);
    for (int i = 0; i < nreq; i++) ADD(" %s", reqs[i]);
    ADD(" (resources/requirements.txt).");
    const Tried *fix = NULL;
    for (int i = 0; i < ntried && !fix; i++)
        if (tried[i].only_missing) fix = &tried[i];
    char pkgs[MAX_REQS * REQ_MAX / 4];
    size_t p = 0;
    pkgs[0] = '\0';
    for (int i = 0; i < nreq; i++) {
        size_t n = strcspn(reqs[i], " <>=!~[;");
        int lacking = !fix; /* with a Python to fix: only what it lacks, else everything */
        for (const char *s = fix ? fix->lacks : ""; fix && *s; s += strcspn(s, " "), s += strspn(s, " "))
            if (strcspn(s, " ") == n && !strncmp(s, reqs[i], n)) lacking = 1;
        if (lacking && p < sizeof pkgs)
            p += (size_t)snprintf(pkgs + p, sizeof pkgs - p, "%s%s", p ? " " : "", pinned(hint, reqs[i]));
    }
    ADD("\nInstall them with:\n  %s -m pip install %s", fix ? fix->path : "python" REQUIRED_VERSION, pkgs);
    ADD("\nor into a virtual environment: python%s -m venv DIR && DIR/bin/python -m pip install %s; then put "
        "DIR/bin first on PATH or set IMPC_FMU_PYTHON=DIR/bin/python", REQUIRED_VERSION, pkgs);
#undef ADD
    log_msg(log, fmi2Error, "logStatusError", "%s", msg);
}

/* Find a Python that can run this FMU, load its libpython and start it; 0 on success. */
static int find_and_start_python(const char *resources, const Log *log) {
    static PyRuntime hint, cand; /* ~90 kB each: not on a host thread's stack (we hold load_lock) */
    static Tried tried[NCAND];
    static char reqs[MAX_REQS][REQ_MAX];
    char cfg[PATH_MAX_LEN], script[PATH_MAX_LEN], reqfile[PATH_MAX_LEN];
    snprintf(cfg, sizeof cfg, "%s/python_runtime.cfg", resources);
    snprintf(script, sizeof script, "%s/python_runtime.py", resources);
    snprintf(reqfile, sizeof reqfile, "%s/requirements.txt", resources);
    memset(tried, 0, sizeof tried);
    char *text = read_file(cfg);
    int have_cfg = text != NULL;
    parse_runtime(text ? text : "", &hint);
    free(text);
    int nreq = read_requirements(reqfile, reqs);
    const char *env = getenv("IMPC_FMU_PYTHON");
    const char *names[NCAND] = {env, hint.executable, "python" REQUIRED_VERSION, "python3"};
    const char *labels[NCAND] = {"IMPC_FMU_PYTHON", "the Python that built this FMU (resources/python_runtime.cfg)",
                                 "python" REQUIRED_VERSION " on PATH", "python3 on PATH"};
    const char *path_env = getenv("PATH");
    int i;
    for (i = 0; i < NCAND; i++) {
        Tried *t = &tried[i];
        t->label = labels[i];
        if (!names[i] || !names[i][0]) {
            snprintf(t->why, sizeof t->why, "%s", i == 0 ? "not set" : have_cfg ? "none recorded" : "none recorded "
                     "(no resources/python_runtime.cfg)");
            continue;
        }
        if (resolve_program(names[i], t->path, sizeof t->path) != 0) {
            snprintf(t->why, sizeof t->why, "%s not found on PATH (%s)", names[i],
                     path_env ? path_env : "unset: /bin:/usr/bin searched");
            continue;
        }
        int dup = -1;
        for (int j = 0; j < i && dup < 0; j++)
            if (tried[j].path[0] && same_python(tried[j].path, t->path)) dup = j;
        if (dup >= 0) {
            snprintf(t->why, sizeof t->why, "the same Python as %d.", dup + 1);
            continue;
        }
        text = ask_python(t->path, script, reqfile, t->why, sizeof t->why);
        if (!text) continue;
        parse_runtime(text, &cand);
        free(text);
        if (judge(&cand, t->why, sizeof t->why, &t->only_missing) != 0) {
            for (int k = 0; k < cand.nmissing; k++)
                snprintf(t->lacks + strlen(t->lacks), sizeof t->lacks - strlen(t->lacks), "%s%.*s", k ? " " : "",
                         (int)strcspn(cand.missing[k], " "), cand.missing[k]);
            continue;
        }
        int rc = start_python(&cand, t->why, sizeof t->why);
        if (rc == 0) break;
        if (rc == -2) {
            log_msg(log, fmi2Error, "logStatusError", "Python %s (%s) passed the checks but did not start: %s; "
                    "no other Python can be tried in this process", t->path, t->label, t->why);
            return -1;
        }
    }
    if (i == NCAND) {
        report_failure(tried, NCAND, reqs, nreq, &hint, log);
        return -1;
    }
    if (env && env[0] && i > 0) /* the user named a Python and it was not used: always say why */
        log_msg(log, fmi2Warning, "logStatusWarning", "IMPC_FMU_PYTHON=%s is not used: %s; running on %s (%s)", env,
                tried[0].why, tried[i].path, tried[i].label);
    else if (log->logging_on)
        log_msg(log, fmi2OK, "logAll", "running on Python %s (%s)", tried[i].path, tried[i].label);
    return 0;
}

/* ------------------------------------------------------------------ loading the pythonfmu library */
static void finalize_once(void) {
    pthread_mutex_lock(&load_lock);
    if (real.handle && real.finalize && !finalized) {
        finalized = 1;
        real.finalize(); /* before its static destructors: see the header */
    }
    pthread_mutex_unlock(&load_lock);
}

static int load_real(const char *resource_location, const Log *log) {
    if (real.handle) return 0;
    IntVoidFn host_is_init = (IntVoidFn)dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (!(host_is_init && host_is_init())) {
        static char resources[PATH_MAX_LEN];
        if (resources_dir(resource_location, resources, sizeof resources) != 0) {
            log_error(log, "cannot locate the FMU's resources folder");
            return -1;
        }
        if (find_and_start_python(resources, log) != 0) return -1;
    }
    char path[PATH_MAX_LEN];
    if (real_library_path(path, sizeof path) != 0 || !is_file(path)) {
        log_error(log, "the FMU's Python wrapper library is missing (%s)", path);
        return -1;
    }
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) {
        log_error(log, "cannot load %s: %s", path, dlerror());
        return -1;
    }
    real.Instantiate = (InstantiateFn)dlsym(h, "fmi2Instantiate");
    real.FreeInstance = (FreeInstanceFn)dlsym(h, "fmi2FreeInstance");
    real.finalize = (void (*)(void))dlsym(h, "finalizePythonInterpreter");
    int ok = real.Instantiate && real.FreeInstance;
#define X_RESOLVE(ret, name, params, args)                                                                   \
    real.name = (ret(*) params)dlsym(h, "fmi2" #name);                                                       \
    ok = ok && real.name;
    FMI2_FUNCTIONS(X_RESOLVE)
#undef X_RESOLVE
    if (!ok) {
        log_error(log, "%s does not export every fmi2 function", path);
        dlclose(h);
        memset(&real, 0, sizeof real);
        return -1;
    }
    real.handle = h; /* never closed: its static destructors must run after finalize_once */
    /* registered after the load, so it runs before the library's static destructors at exit();
       when this loader is unloaded first (fmpy's freeLibrary), glibc runs it at that dlclose */
    atexit(finalize_once);
    return 0;
}

/* ------------------------------------------------------------------ the exported FMI 2.0 API */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String guid,
                                     fmi2String resourceLocation, const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn) {
    Log log = {functions, instanceName, loggingOn};
    pthread_mutex_lock(&load_lock);
    int rc = load_real(resourceLocation, &log);
    pthread_mutex_unlock(&load_lock);
    if (rc != 0) return NULL;
    return real.Instantiate(instanceName, fmuType, guid, resourceLocation, functions, visible, loggingOn);
}

EXPORT void fmi2FreeInstance(fmi2Component c) {
    if (real.FreeInstance && c) real.FreeInstance(c);
}

#define X_EXPORT(ret, name, params, args)                                                                    \
    EXPORT ret fmi2##name params { return real.name ? real.name args : fmi2Error; }
FMI2_FUNCTIONS(X_EXPORT)
#undef X_EXPORT
