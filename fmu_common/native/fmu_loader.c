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
 *  2. Otherwise it reads the Python the FMU was built against from
 *     resources/python_runtime.cfg (or, when the environment variable
 *     IMPC_FMU_PYTHON names a Python executable, asks that Python by running
 *     resources/python_runtime.py), loads that libpython with RTLD_GLOBAL (or
 *     promotes an already loaded copy to global scope), initialises it without
 *     signal handlers and without the site module, adds the recorded
 *     site-packages with site.addsitedir (so .pth files work, as in a venv)
 *     and releases the GIL. The loader owns that interpreter and never
 *     finalises it (pythonfmu then never initialises or finalises one).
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
 * C99 + POSIX (dlfcn, pthread, posix_spawn); Linux. No Python headers needed.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <pthread.h>
#include <spawn.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>
#include <wchar.h>

#include "fmi2_abi.h"

extern char **environ;

#define EXPORT FMI2_EXPORT
#define MSG_MAX 4096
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
} Log;

static void log_error(const Log *log, const char *fmt, ...) {
    char raw[MSG_MAX], esc[2 * MSG_MAX];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(raw, sizeof raw, fmt, ap);
    va_end(ap);
    fmi2_escape_percent(raw, esc, sizeof esc);
    if (log->cb && log->cb->logger)
        log->cb->logger(log->cb->componentEnvironment, log->instance ? log->instance : "?", fmi2Error,
                        "logStatusError", esc);
    else
        fprintf(stderr, "[fmu_loader] %s: %s\n", log->instance ? log->instance : "?", raw);
}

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

/* ------------------------------------------------------------------ the recorded Python */
typedef struct {
    char version[16];
    char libpython[PATH_MAX_LEN];
    char home[PATH_MAX_LEN];
    char site[MAX_SITES][PATH_MAX_LEN];
    int nsite;
} PyRuntime;

/* key=value lines; '#' comments; "site" may repeat */
static int parse_runtime(const char *text, PyRuntime *rt) {
    memset(rt, 0, sizeof *rt);
    const char *line = text;
    while (line && *line) {
        const char *end = strchr(line, '\n');
        size_t len = end ? (size_t)(end - line) : strlen(line);
        const char *eq = memchr(line, '=', len);
        if (line[0] != '#' && eq) {
            size_t klen = (size_t)(eq - line), vlen = len - klen - 1;
            const char *v = eq + 1;
            char *dst = NULL;
            size_t cap = 0;
            if (klen == 7 && !strncmp(line, "version", 7)) dst = rt->version, cap = sizeof rt->version;
            else if (klen == 9 && !strncmp(line, "libpython", 9)) dst = rt->libpython, cap = sizeof rt->libpython;
            else if (klen == 4 && !strncmp(line, "home", 4)) dst = rt->home, cap = sizeof rt->home;
            else if (klen == 4 && !strncmp(line, "site", 4) && rt->nsite < MAX_SITES)
                dst = rt->site[rt->nsite++], cap = PATH_MAX_LEN;
            if (dst) snprintf(dst, cap, "%.*s", (int)vlen, v);
        }
        line = end ? end + 1 : NULL;
    }
    return (rt->version[0] && rt->libpython[0] && rt->home[0]) ? 0 : -1;
}

static char *read_file(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) return NULL;
    char *buf = calloc(1, 65536);
    if (buf) fread(buf, 1, 65535, f);
    fclose(f);
    return buf;
}

/* Run `python resources/python_runtime.py` (no shell) and capture what it prints. */
static char *ask_python(const char *python, const char *script, const Log *log) {
    int fd[2];
    if (pipe(fd) != 0) return NULL;
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, fd[1], STDOUT_FILENO);
    posix_spawn_file_actions_addclose(&fa, fd[0]);
    char *argv[] = {(char *)python, (char *)script, NULL};
    pid_t pid;
    int rc = posix_spawnp(&pid, python, &fa, NULL, argv, environ); /* a bare name is looked up in PATH */
    posix_spawn_file_actions_destroy(&fa);
    close(fd[1]);
    if (rc != 0) {
        close(fd[0]);
        log_error(log, "IMPC_FMU_PYTHON=%s cannot be run: %s", python, strerror(rc));
        return NULL;
    }
    char *buf = calloc(1, 65536);
    size_t got = 0;
    ssize_t k;
    while (buf && got < 65535 && (k = read(fd[0], buf + got, 65535 - got)) > 0) got += (size_t)k;
    close(fd[0]);
    int status = 0;
    waitpid(pid, &status, 0);
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
        log_error(log, "IMPC_FMU_PYTHON=%s failed to describe itself (running %s)", python, script);
        free(buf);
        return NULL;
    }
    return buf;
}

static int load_runtime(const char *resources, PyRuntime *rt, const Log *log) {
    char path[PATH_MAX_LEN];
    const char *override = getenv("IMPC_FMU_PYTHON");
    char *text;
    if (override && *override) {
        snprintf(path, sizeof path, "%s/python_runtime.py", resources);
        text = ask_python(override, path, log);
        if (!text) return -1;
    } else {
        snprintf(path, sizeof path, "%s/python_runtime.cfg", resources);
        text = read_file(path);
        if (!text) {
            log_error(log, "cannot read %s (the Python this FMU was built against); set IMPC_FMU_PYTHON to a "
                           "Python 3.11 executable that has the FMU's requirements", path);
            return -1;
        }
    }
    int rc = parse_runtime(text, rt);
    free(text);
    if (rc != 0) log_error(log, "incomplete Python description (need version, libpython, home) from %s",
                           override && *override ? override : path);
    return rc;
}

/* ------------------------------------------------------------------ starting Python when the host has none */
typedef int (*IntVoidFn)(void);

static int start_python(const PyRuntime *rt, const Log *log) {
    if (strcmp(rt->version, "3.11") != 0) {
        log_error(log, "this FMU's binary is built for Python 3.11, the configured Python is %s", rt->version);
        return -1;
    }
    void *lib = dlopen(rt->libpython, RTLD_NOW | RTLD_GLOBAL | RTLD_NOLOAD); /* loaded locally already? */
    if (!lib) lib = dlopen(rt->libpython, RTLD_NOW | RTLD_GLOBAL);
    if (!lib) {
        log_error(log, "cannot load libpython: %s (set IMPC_FMU_PYTHON to a Python 3.11 executable built with "
                       "--enable-shared)", dlerror());
        return -1;
    }
    IntVoidFn is_init = (IntVoidFn)dlsym(lib, "Py_IsInitialized");
    if (is_init && is_init()) return 0;
    char probe[2 * PATH_MAX_LEN];
    snprintf(probe, sizeof probe, "%s/lib/python%s/encodings/__init__.py", rt->home, rt->version);
    if (!is_file(probe)) {
        log_error(log, "Python home %s has no standard library (%s missing)", rt->home, probe);
        return -1;
    }
    wchar_t *(*decode)(const char *, size_t *) = (wchar_t * (*)(const char *, size_t *)) dlsym(lib, "Py_DecodeLocale");
    void (*set_home)(const wchar_t *) = (void (*)(const wchar_t *))dlsym(lib, "Py_SetPythonHome");
    void (*init_ex)(int) = (void (*)(int))dlsym(lib, "Py_InitializeEx");
    int (*run)(const char *) = (int (*)(const char *))dlsym(lib, "PyRun_SimpleString");
    void *(*save_thread)(void) = (void *(*)(void))dlsym(lib, "PyEval_SaveThread");
    int *no_site = (int *)dlsym(lib, "Py_NoSiteFlag");
    if (!decode || !set_home || !init_ex || !run || !save_thread || !no_site || !is_init) {
        log_error(log, "%s lacks a Python C-API function this loader needs", rt->libpython);
        return -1;
    }
    static wchar_t *home_w = NULL; /* Py_SetPythonHome keeps the pointer: never freed */
    home_w = decode(rt->home, NULL);
    if (!home_w) {
        log_error(log, "cannot decode the Python home %s", rt->home);
        return -1;
    }
    set_home(home_w);
    *no_site = 1; /* as in a venv: only the recorded site-packages, added below */
    init_ex(0);   /* 0: the host keeps its signal handlers */
    if (!is_init()) {
        log_error(log, "Python failed to initialise from %s", rt->home);
        return -1;
    }
    /* site.addsitedir for every recorded folder (processes .pth files); paths as hex-escaped bytes */
    size_t cap = 256 + (size_t)rt->nsite * 4 * PATH_MAX_LEN;
    char *code = malloc(cap), *w = code;
    if (!code) return -1;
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
        log_error(log, "adding the site-packages of the configured Python failed");
        return -1;
    }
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
        static PyRuntime rt; /* ~70 kB: not on a host thread's stack (we hold load_lock) */
        if (resources_dir(resource_location, resources, sizeof resources) != 0) {
            log_error(log, "cannot locate the FMU's resources folder");
            return -1;
        }
        if (load_runtime(resources, &rt, log) != 0 || start_python(&rt, log) != 0) return -1;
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
    Log log = {functions, instanceName};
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
