/* host_lib.h - what the test hosts chost.c (FMI 2.0) and chost3.c (FMI 3.0) share: loading the FMU's
 * library (dlopen; LoadLibrary on Windows, also under wine), looking up its functions (SYM), and
 * setting the x87 precision control (the floating-point state a host process may leave, which the
 * native FMUs' results must not depend on; x86 and x86-64 with GCC or Clang, a no-op elsewhere). */
#ifndef IMPC_HOST_LIB_H
#define IMPC_HOST_LIB_H

#include <stdio.h>

#ifdef _WIN32
#include <windows.h>
typedef HMODULE Lib;
static inline Lib lib_open(const char *path) { return LoadLibraryA(path); }
static inline void *lib_sym(Lib l, const char *name) { return (void *)GetProcAddress(l, name); }
static inline void lib_close(Lib l) { FreeLibrary(l); }
static inline const char *lib_error(void) { return "LoadLibraryA failed"; }
#else
#include <dlfcn.h>
typedef void *Lib;
static inline Lib lib_open(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static inline void *lib_sym(Lib l, const char *name) { return dlsym(l, name); }
static inline void lib_close(Lib l) { dlclose(l); }
static inline const char *lib_error(void) { return dlerror(); }
#endif

/* look up `name` in `lib` as `type var`; exit 2 from main when it is missing */
#define SYM(var, type, name)                                                                                 \
    type var = (type)lib_sym(lib, name);                                                                       \
    if (!var) {                                                                                              \
        fprintf(stderr, "missing %s\n", name);                                                               \
        return 2;                                                                                            \
    }

static inline void set_x87_precision(int bits) {
#if defined(__GNUC__) && (defined(__x86_64__) || defined(__i386__))
    unsigned short cw;
    __asm__ volatile("fnstcw %0" : "=m"(cw));
    cw = (unsigned short)((cw & ~0x300u) | (bits == 53 ? 0x200u : 0x300u));
    __asm__ volatile("fldcw %0" : : "m"(cw));
#else
    (void)bits;
#endif
}

#endif
