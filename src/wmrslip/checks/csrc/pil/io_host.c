/* The PIL replay's I/O on the host: stdio, in the current directory. */
#include <stdio.h>

#include "pil_io.h"

static FILE *files[2];

int pil_open(const char *name, int write)
{
    files[write] = fopen(name, write ? "wb" : "rb");
    return files[write] ? write : -1;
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
}

int main(void)
{
    return pil_main();
}
