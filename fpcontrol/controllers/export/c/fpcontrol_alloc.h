/* Force-included (-include fpcontrol_alloc.h) into the QP solver's sources only: their
 * malloc/calloc/free draw from one static arena of the controller library, so nothing
 * is taken from the heap. The arena is rewound before every solver set-up
 * (fpcontrol_arena_rewind); a request beyond its size returns NULL, which the solver
 * reports as a failed set-up (a NUMERICAL_FAILURE step, never a crash). */
#ifndef FPCONTROL_ALLOC_H
#define FPCONTROL_ALLOC_H
#include <stddef.h>
#include <stdlib.h>

void *fpcontrol_arena_malloc(size_t size);
void *fpcontrol_arena_calloc(size_t count, size_t size);
void fpcontrol_arena_free(void *ptr);
void fpcontrol_arena_rewind(void);
int fpcontrol_arena_failed(void);

#define malloc(size) fpcontrol_arena_malloc(size)
#define calloc(count, size) fpcontrol_arena_calloc(count, size)
#define free(ptr) fpcontrol_arena_free(ptr)
#endif
