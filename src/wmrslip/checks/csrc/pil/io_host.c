/* The PIL replay's I/O on the host: stdio, in the current directory. */
#include <stdio.h>

#include "pil_io.h"

static FILE *files[4];

int pil_open(const char *name, int write)
{
    int fd = 0;
    while (fd < 4 && files[fd] != NULL) {
        ++fd;
    }
    if (fd == 4 || (files[fd] = fopen(name, write ? "wb" : "rb")) == NULL) {
        return -1;
    }
    return fd;
}

int pil_read(int fd, void *buf, unsigned len)
{
    return fread(buf, 1, len, files[fd]) == len ? 0 : -1;
}

int pil_write(int fd, const void *buf, unsigned len)
{
    return fwrite(buf, 1, len, files[fd]) == len ? 0 : -1;
}

void pil_close(int fd)
{
    fclose(files[fd]);
    files[fd] = NULL;
}

int main(void)
{
    return pil_main();
}
