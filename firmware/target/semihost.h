#ifndef MAGMAN_SEMIHOST_H
#define MAGMAN_SEMIHOST_H
#include <stdint.h>
void sh_puts(const char *s);
void sh_exit(int code);
#endif
