/* File I/O of the PIL replay: stdio on the host (io_host.c), semihosting
 * on the target (startup.c). Read/write return 0 when all bytes moved. */
#ifndef PIL_IO_H
#define PIL_IO_H
int pil_open(const char *name, int write);
int pil_read(int fd, void *buf, unsigned len);
int pil_write(int fd, const void *buf, unsigned len);
void pil_close(int fd);
int pil_main(void);
#endif
