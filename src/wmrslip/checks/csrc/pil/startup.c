/*
 * Bare-metal start-up for the PIL replay on a Cortex-M4F (qemu-system-arm
 * -M mps2-an386): a minimal vector table, the reset handler (copy .data,
 * zero .bss, enable the FPU, call pil_main, exit through semihosting) and
 * the semihosting calls behind pil_io.h (ARM semihosting: BKPT 0xAB, the
 * operation in r0, a pointer to its arguments in r1).
 */
#include <stdint.h>

#include "pil_io.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss;
/* The linker script's top of the stack, declared as a function so that the
 * vector table is one array of function pointers (strict ISO C). */
extern void _estack(void);
void Reset_Handler(void);
void Default_Handler(void);

/* Initial stack pointer, reset, then the 14 system exceptions. */
__attribute__((section(".isr_vector"), used)) static void (*const vectors[16])(void) = {
    _estack, Reset_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler,
    Default_Handler, 0, Default_Handler, Default_Handler,
};

enum { SYS_OPEN = 0x01, SYS_CLOSE = 0x02, SYS_WRITE = 0x05, SYS_READ = 0x06, SYS_EXIT = 0x18 };

static int semihost(int op, void *arg)
{
    register int r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

static unsigned length(const char *s)
{
    unsigned n = 0;
    while (s[n] != '\0') {
        ++n;
    }
    return n;
}

int pil_open(const char *name, int write)
{
    uint32_t args[3];
    args[0] = (uint32_t)(uintptr_t)name;
    args[1] = write ? 5u : 1u; /* "wb" : "rb" */
    args[2] = length(name);
    return semihost(SYS_OPEN, args);
}

int pil_read(int fd, void *buf, unsigned len)
{
    uint32_t args[3];
    args[0] = (uint32_t)fd;
    args[1] = (uint32_t)(uintptr_t)buf;
    args[2] = len;
    return semihost(SYS_READ, args); /* bytes not read */
}

int pil_write(int fd, const void *buf, unsigned len)
{
    uint32_t args[3];
    args[0] = (uint32_t)fd;
    args[1] = (uint32_t)(uintptr_t)buf;
    args[2] = len;
    return semihost(SYS_WRITE, args); /* bytes not written */
}

void pil_close(int fd)
{
    uint32_t args[1];
    args[0] = (uint32_t)fd;
    (void)semihost(SYS_CLOSE, args);
}

static void pil_exit(int ok)
{
    /* ADP_Stopped_ApplicationExit (exit status 0) or ADP_Stopped_RunTimeErrorUnknown */
    (void)semihost(SYS_EXIT, (void *)(uintptr_t)(ok ? 0x20026u : 0x20023u));
    for (;;) {
    }
}

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst;
    volatile uint32_t *cpacr = (volatile uint32_t *)0xE000ED88u;
    for (dst = &_sdata; dst < &_edata; ++dst) {
        *dst = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
    *cpacr |= 0xFu << 20; /* CP10, CP11: full access to the FPU */
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    pil_exit(pil_main() == 0);
}

void Default_Handler(void)
{
    pil_exit(0);
}
