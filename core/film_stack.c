/* Planar multilayer stacks and the stack-file parser. */
#include "film_stack.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_REPEAT 1000000
#define MAX_DEPTH 32
#define MAX_FIELDS 3
#define SEPARATORS " \t\r"

void film_stack_init(struct film_stack *stack, double complex ambient_index,
		     double complex substrate_index)
{
	stack->ambient_index = ambient_index;
	stack->substrate_index = substrate_index;
	stack->layer_count = 0;
	stack->layer_capacity = 0;
	stack->layers = NULL;
}

static int set_capacity(struct film_stack *stack, int capacity)
{
	struct film_layer *layers = realloc(stack->layers, (size_t)capacity * sizeof(*layers));

	if (!layers)
		return -ENOMEM;
	stack->layers = layers;
	stack->layer_capacity = capacity;
	return 0;
}

int film_stack_add_layer(struct film_stack *stack, double complex index, double thickness_nm)
{
	int ret;

	if (!isfinite(thickness_nm) || thickness_nm < 0 || !isfinite(creal(index)) ||
	    !isfinite(cimag(index)) || cimag(index) < 0)
		return -EINVAL;
	if (stack->layer_count >= FILM_STACK_MAX_LAYERS)
		return -E2BIG;
	if (stack->layer_count == stack->layer_capacity) {
		int capacity = stack->layer_capacity ? 2 * stack->layer_capacity : 8;

		if (capacity > FILM_STACK_MAX_LAYERS)
			capacity = FILM_STACK_MAX_LAYERS;
		ret = set_capacity(stack, capacity);
		if (ret)
			return ret;
	}
	stack->layers[stack->layer_count].index = index;
	stack->layers[stack->layer_count].thickness_nm = thickness_nm;
	stack->layer_count++;
	return 0;
}

void film_stack_free(struct film_stack *stack)
{
	free(stack->layers);
	stack->layers = NULL;
	stack->layer_count = 0;
	stack->layer_capacity = 0;
}

/*
 * Parser. Pass 1 turns lines into a flat list of layer / repeat / end directives (ambient and
 * substrate go straight into the stack) and pairs each repeat with its end. Pass 2 counts the
 * expanded layers without allocating; pass 3 expands into exactly that much room.
 */

enum directive_kind { D_AMBIENT, D_SUBSTRATE, D_LAYER, D_REPEAT, D_END };

struct directive {
	enum directive_kind kind;
	int line;
	double n, k, thickness_nm;	/* layer */
	long count;			/* repeat */
	int end;			/* repeat: index of its matching end */
	long long body_layers;		/* repeat: layers in one pass of the body */
};

static const struct syntax {
	const char *name;
	enum directive_kind kind;
	int min_fields, max_fields;
	const char *field[MAX_FIELDS];
} syntaxes[] = {
	{ "ambient", D_AMBIENT, 1, 2, { "n", "k" } },
	{ "substrate", D_SUBSTRATE, 1, 2, { "n", "k" } },
	{ "layer", D_LAYER, 3, 3, { "n", "k", "thickness_nm" } },
	{ "repeat", D_REPEAT, 1, 1, { "count" } },
	{ "end", D_END, 0, 0, { NULL } },
};

struct parser {
	struct film_stack *stack;
	const char *origin;
	char *err;
	size_t err_len;
	struct directive *dir;
	int count, capacity;
	int open[MAX_DEPTH];	/* indices of the repeats not yet closed */
	int depth;
	int ambient_line, substrate_line;	/* 0 until seen */
};

/* n + ik exactly, even for non-finite parts (C11 6.2.5: laid out as double[2]). */
static double complex make_index(double n, double k)
{
	double complex z;

	((double *)&z)[0] = n;
	((double *)&z)[1] = k;
	return z;
}

/* "origin:line: what" into err, or "origin: what" when line is 0. */
__attribute__((format(printf, 3, 4)))
static int fail(struct parser *p, int line, const char *fmt, ...)
{
	va_list ap;
	int n;

	if (!p->err || !p->err_len)
		return -EINVAL;
	if (line > 0)
		n = snprintf(p->err, p->err_len, "%s:%d: ", p->origin, line);
	else
		n = snprintf(p->err, p->err_len, "%s: ", p->origin);
	if (n >= 0 && (size_t)n < p->err_len) {
		va_start(ap, fmt);
		vsnprintf(p->err + n, p->err_len - (size_t)n, fmt, ap);
		va_end(ap);
	}
	return -EINVAL;
}

static int out_of_memory(struct parser *p)
{
	fail(p, 0, "out of memory");
	return -ENOMEM;
}

/* A finite number that uses the whole token. */
static bool parse_number(const char *tok, double *out)
{
	char *end;
	double v = strtod(tok, &end);

	if (end == tok || *end || !isfinite(v))
		return false;
	*out = v;
	return true;
}

static int push_directive(struct parser *p, const struct directive *d)
{
	if (p->count == p->capacity) {
		int capacity = p->capacity ? 2 * p->capacity : 16;
		struct directive *dir;

		if (p->capacity > INT_MAX / 2)
			return out_of_memory(p);
		dir = realloc(p->dir, (size_t)capacity * sizeof(*dir));
		if (!dir)
			return out_of_memory(p);
		p->dir = dir;
		p->capacity = capacity;
	}
	p->dir[p->count++] = *d;
	return 0;
}

static int parse_repeat(struct parser *p, struct directive *d, const char *tok)
{
	char *end;
	long count;

	errno = 0;
	count = strtol(tok, &end, 10);
	if (end == tok || *end || errno == ERANGE || count < 1)
		return fail(p, d->line, "repeat count '%s' is not a positive integer", tok);
	if (count > MAX_REPEAT)
		return fail(p, d->line, "repeat count '%s' is over %d", tok, MAX_REPEAT);
	if (p->depth == MAX_DEPTH)
		return fail(p, d->line, "'repeat' nested more than %d deep", MAX_DEPTH);
	d->count = count;
	p->open[p->depth++] = p->count;
	return push_directive(p, d);
}

static int parse_end(struct parser *p, struct directive *d)
{
	if (!p->depth)
		return fail(p, d->line, "'end' without 'repeat'");
	p->dir[p->open[--p->depth]].end = p->count;
	return push_directive(p, d);
}

/* ambient, substrate or layer: fields are numbers (k defaults to 0). */
static int parse_medium(struct parser *p, struct directive *d, const struct syntax *syn,
			char **field, int nfields)
{
	double v[MAX_FIELDS] = { 0 };
	int *seen;
	int i;

	if (d->kind != D_LAYER) {
		seen = d->kind == D_AMBIENT ? &p->ambient_line : &p->substrate_line;
		if (p->depth)
			return fail(p, d->line, "'%s' inside 'repeat'", syn->name);
		if (*seen)
			return fail(p, d->line, "'%s' given twice (first on line %d)", syn->name,
				    *seen);
		*seen = d->line;
	}
	for (i = 0; i < nfields; i++)
		if (!parse_number(field[i], &v[i]))
			return fail(p, d->line, "'%s' %s '%s' is not a number", syn->name,
				    syn->field[i], field[i]);
	d->n = v[0];
	d->k = v[1];
	d->thickness_nm = v[2];
	if (d->n <= 0)
		return fail(p, d->line, "'%s' n must be positive, not %g", syn->name, d->n);
	if (d->k < 0)
		return fail(p, d->line, "'%s' k must not be negative, not %g", syn->name, d->k);
	if (d->thickness_nm < 0)
		return fail(p, d->line, "'%s' thickness_nm must not be negative, not %g",
			    syn->name, d->thickness_nm);

	switch (d->kind) {
	case D_AMBIENT:
		if (d->k != 0)
			return fail(p, d->line, "ambient must not absorb (k = %g)", d->k);
		p->stack->ambient_index = make_index(d->n, d->k);
		return 0;
	case D_SUBSTRATE:
		p->stack->substrate_index = make_index(d->n, d->k);
		return 0;
	default:
		return push_directive(p, d);
	}
}

/* One line, modified in place: comment cut off, tokens NUL-terminated. */
static int parse_line(struct parser *p, int line, char *text)
{
	char *tok[1 + MAX_FIELDS + 1];	/* directive, fields, one extra to detect excess */
	const struct syntax *syn = NULL;
	struct directive d = { .line = line };
	char *s = text;
	int ntok = 0, nfields;
	size_t i;

	s[strcspn(s, "#")] = '\0';
	while (ntok < (int)(sizeof(tok) / sizeof(tok[0]))) {
		s += strspn(s, SEPARATORS);
		if (!*s)
			break;
		tok[ntok++] = s;
		s += strcspn(s, SEPARATORS);
		if (*s)
			*s++ = '\0';
	}
	if (!ntok)
		return 0;

	for (i = 0; i < sizeof(syntaxes) / sizeof(syntaxes[0]); i++)
		if (!strcmp(tok[0], syntaxes[i].name))
			syn = &syntaxes[i];
	if (!syn)
		return fail(p, line, "unknown directive '%s'", tok[0]);
	nfields = ntok - 1;
	if (nfields < syn->min_fields)
		return fail(p, line, "'%s' is missing its %s field", syn->name,
			    syn->field[nfields]);
	if (nfields > syn->max_fields)
		return fail(p, line, "'%s' has an extra field '%s'", syn->name,
			    tok[1 + syn->max_fields]);

	d.kind = syn->kind;
	switch (d.kind) {
	case D_REPEAT:
		return parse_repeat(p, &d, tok[1]);
	case D_END:
		return parse_end(p, &d);
	default:
		return parse_medium(p, &d, syn, tok + 1, nfields);
	}
}

/* Layers in dir[begin, end), recording each repeat's body size; fails past the cap. */
static int measure(struct parser *p, int begin, int end, long long *layers)
{
	long long total = 0;
	int i, ret;

	for (i = begin; i < end; i++) {
		struct directive *d = &p->dir[i];
		long long add = 1;

		if (d->kind == D_REPEAT) {
			ret = measure(p, i + 1, d->end, &d->body_layers);
			if (ret)
				return ret;
			add = d->body_layers * d->count;	/* <= 1e6 * 1e6: no overflow */
			i = d->end;
		}
		total += add;
		if (total > FILM_STACK_MAX_LAYERS)
			return fail(p, d->line, "stack expands past %d layers",
				    FILM_STACK_MAX_LAYERS);
	}
	*layers = total;
	return 0;
}

static int expand(struct film_stack *stack, const struct directive *dir, int begin, int end)
{
	long c;
	int i, ret;

	for (i = begin; i < end; i++) {
		const struct directive *d = &dir[i];

		if (d->kind == D_LAYER) {
			ret = film_stack_add_layer(stack, make_index(d->n, d->k), d->thickness_nm);
			if (ret)
				return ret;
		} else if (d->kind == D_REPEAT) {
			/* Skipping empty bodies keeps the work proportional to the layers made. */
			for (c = 0; d->body_layers && c < d->count; c++) {
				ret = expand(stack, dir, i + 1, d->end);
				if (ret)
					return ret;
			}
			i = d->end;
		}
	}
	return 0;
}

int film_stack_parse(struct film_stack *stack, const char *text, const char *origin, char *err,
		     size_t err_len)
{
	struct parser p = {
		.stack = stack,
		.origin = origin ? origin : "<stack>",
		.err = err,
		.err_len = err_len,
	};
	char *copy, *line, *next;
	long long total;
	size_t len;
	int line_no = 0, ret;

	film_stack_init(stack, 1.0, 1.0);
	if (err && err_len)
		err[0] = '\0';
	if (!text)
		text = "";

	len = strlen(text);
	copy = malloc(len + 1);
	if (!copy)
		return out_of_memory(&p);
	memcpy(copy, text, len + 1);

	for (line = copy; *line; line = next) {
		next = strchr(line, '\n');
		if (next)
			*next++ = '\0';
		else
			next = line + strlen(line);
		ret = parse_line(&p, ++line_no, line);
		if (ret)
			goto free_directives;
	}
	if (p.depth) {
		ret = fail(&p, p.dir[p.open[p.depth - 1]].line, "'repeat' without 'end'");
		goto free_directives;
	}
	if (!p.ambient_line || !p.substrate_line) {
		ret = fail(&p, line_no ? line_no : 1, "no '%s' line",
			   p.ambient_line ? "substrate" : "ambient");
		goto free_directives;
	}

	ret = measure(&p, 0, p.count, &total);
	if (ret)
		goto free_directives;
	if (total) {
		ret = set_capacity(stack, (int)total);
		if (ret) {
			ret = out_of_memory(&p);
			goto free_directives;
		}
	}
	ret = expand(stack, p.dir, 0, p.count);
	if (ret) {
		if (ret == -ENOMEM)
			out_of_memory(&p);
		else
			fail(&p, 0, "cannot add layer (error %d)", ret);
		goto free_layers;
	}

	free(p.dir);
	free(copy);
	return 0;

free_layers:
	film_stack_free(stack);
free_directives:
	free(p.dir);
	free(copy);
	return ret;
}
