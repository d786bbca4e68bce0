/* A planar multilayer: an ambient medium, layers with complex index and thickness, a substrate. */
#ifndef PEARLRIG_FILM_STACK_H
#define PEARLRIG_FILM_STACK_H

#include <complex.h>
#include <stddef.h>

/* Refractive index n + ik (k >= 0 absorbs; fields go as exp(i(kz - wt))). */
struct film_layer {
	double complex index;
	double thickness_nm;
};

struct film_stack {
	double complex ambient_index;   /* incident medium; must not absorb (k = 0) */
	double complex substrate_index; /* exit medium; may absorb */
	int layer_count;
	int layer_capacity;
	struct film_layer *layers;      /* ambient side first */
};

/* Hard cap on layers, so a runaway 'repeat' cannot eat the machine. */
#define FILM_STACK_MAX_LAYERS 1000000

void film_stack_init(struct film_stack *stack, double complex ambient_index,
		     double complex substrate_index);
/* Append a layer. Returns 0, -EINVAL (negative or non-finite thickness, k < 0), -E2BIG past
 * FILM_STACK_MAX_LAYERS, -ENOMEM. */
int film_stack_add_layer(struct film_stack *stack, double complex index, double thickness_nm);
void film_stack_free(struct film_stack *stack);

/* Parse the stack-file format (see README: ambient, layer, repeat N ... end, substrate; '#'
 * comments). `origin` names the text in messages. On error returns -EINVAL and writes
 * "origin:line: what" into err. The stack is initialised either way; free it. */
int film_stack_parse(struct film_stack *stack, const char *text, const char *origin, char *err,
		     size_t err_len);

#endif
