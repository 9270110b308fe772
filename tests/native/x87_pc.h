/* x87_pc.h - set the x87 FPU's precision control (53 or 64 bits), for the test programs here: the
 * floating-point state a host process may leave, which the native FMUs' results must not depend on.
 * x86 and x86-64 with GCC or Clang; a no-op elsewhere. */
#ifndef IMPC_X87_PC_H
#define IMPC_X87_PC_H

static void set_x87_precision(int bits) {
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
