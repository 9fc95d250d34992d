/* Host driver of the vector runner (pytest builds and runs it). */
#include <stdio.h>

#include "vectors.h"

static void put(const char *s) { puts(s); }

int main(void) { return run_vectors(put, NULL, 0u) == 0 ? 0 : 1; }
