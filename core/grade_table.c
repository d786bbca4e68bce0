/* The grade table (grade_table.h): the INI reader and the classification.
 *
 * libinih reads through read_line(), which counts lines so that every message names
 * file:line, and sees every section header itself (inih reports keys only, so an empty
 * [grade B] would otherwise go unseen). Keys are checked as they come; what needs the whole
 * file (the last class is inf, grades name classes that exist, the last grade has no
 * requirements, no grade is shadowed by an earlier one) is checked at the end against the
 * line that set it. The table is built in a scratch copy and only copied out on success. */
#include "grade_table.h"

#include <errno.h>
#include <ini.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "colour.h"
#include "ini_lines.h"

#define SHAPE_COUNT ((int)SHAPE_BAROQUE + 1)
#define ALL_SHAPES ((1u << SHAPE_COUNT) - 1u)
#define VALUE_LEN 256
#define SIZE_STEP_DEFAULT_MM 0.5

enum sec_kind {
	SEC_NONE,          /* before the first header */
	SEC_BAD,           /* a header that failed (the error is recorded) */
	SEC_SIZE,
	SEC_LUSTER,
	SEC_SURFACE,
	SEC_OVERTONE_SETTINGS, /* [overtone] */
	SEC_BODY_COLOUR,   /* [body-colour NAME] */
	SEC_OVERTONE,      /* [overtone NAME] */
	SEC_GRADE,         /* [grade NAME] */
};

/* Where each part of a colour box or grade was set. */
struct colour_src {
	int line, lightness_line, chroma_line, hue_line;
};

struct grade_src {
	int line, luster_line, surface_line, shapes_line;
	char luster[VALUE_LEN], surface[VALUE_LEN];
};

struct parse {
	struct ini_lines in; /* the file, and the line the reader handed to inih last */
	const char *path;
	int error_line;    /* first error found here (0: none) */
	char error[512];
	struct grade_table t;
	enum sec_kind sec;
	int idx;           /* the colour or grade the current section adds */
	char sec_name[VALUE_LEN];
	int size_line, luster_line, surface_line, overtone_line; /* section headers */
	int step_line, min_chroma_line;
	int luster_lines[GRADE_MAX_CLASSES], surface_lines[GRADE_MAX_CLASSES];
	struct colour_src body_src[GRADE_MAX_COLOURS], overtone_src[GRADE_MAX_COLOURS];
	struct grade_src grade_src[GRADE_MAX_GRADES];
};

static int fail_line(struct parse *p, int line, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

/* The first error wins. Returns 0 (inih: this line failed). */
static int fail_line(struct parse *p, int line, const char *fmt, ...)
{
	va_list ap;

	if (p->error_line)
		return 0;
	p->error_line = line > 0 ? line : 1;
	va_start(ap, fmt);
	vsnprintf(p->error, sizeof(p->error), fmt, ap);
	va_end(ap);
	return 0;
}

#define fail(p, ...) fail_line((p), (p)->in.line, __VA_ARGS__)

/* ---- values ------------------------------------------------------------------------------ */

static void trim(char *s)
{
	size_t start = strspn(s, " \t"), len = strlen(s);

	while (len > start && (s[len - 1] == ' ' || s[len - 1] == '\t' || s[len - 1] == '\r' ||
			       s[len - 1] == '\n'))
		len--;
	memmove(s, s + start, len - start);
	s[len - start] = '\0';
}

/* "value  # comment": inih strips only ';' comments, the project's files use '#' too. */
static void strip_hash_comment(char *v)
{
	for (char *q = v; *q; q++) {
		if (*q == '#' && (q == v || q[-1] == ' ' || q[-1] == '\t')) {
			*q = '\0';
			break;
		}
	}
	trim(v);
}

/* A finite number, or with allow_inf "inf"/"infinity" for +inf. */
static int parse_number(const char *text, bool allow_inf, double *out)
{
	char *end;

	if (allow_inf && (!strcasecmp(text, "inf") || !strcasecmp(text, "infinity"))) {
		*out = INFINITY;
		return 0;
	}
	errno = 0;
	*out = strtod(text, &end);
	return end != text && *end == '\0' && !errno && isfinite(*out) ? 0 : -EINVAL;
}

/* Split a comma list into trimmed fields, in place. Returns the count, or -EINVAL for an
 * empty field or more than max. */
static int split_list(char *text, char **fields, int max)
{
	int n = 0;
	char *q = text;

	for (;;) {
		char *comma = strchr(q, ',');

		if (comma)
			*comma = '\0';
		if (n == max)
			return -EINVAL;
		trim(q);
		if (!*q)
			return -EINVAL;
		fields[n++] = q;
		if (!comma)
			return n;
		q = comma + 1;
	}
}

/* "a, b": two numbers, b may be inf when allow_inf. */
static int parse_pair(const char *text, bool allow_inf, double v[2])
{
	char buf[VALUE_LEN], *fields[2];

	if (strlen(text) >= sizeof(buf))
		return -EINVAL;
	strcpy(buf, text);
	if (split_list(buf, fields, 2) != 2)
		return -EINVAL;
	return parse_number(fields[0], false, &v[0]) || parse_number(fields[1], allow_inf, &v[1]) ?
		       -EINVAL :
		       0;
}

static int shape_from_name(const char *name)
{
	for (int s = 0; s < SHAPE_COUNT; s++)
		if (!strcasecmp(name, vision_shape_name((enum pearl_shape_class)s)))
			return s;
	return -1;
}

static bool reserved_name(const char *name)
{
	return !strcasecmp(name, GRADE_COLOUR_OTHER) || !strcasecmp(name, GRADE_OVERTONE_NONE);
}

/* ---- sections ---------------------------------------------------------------------------- */

/* A singleton section ([size], [luster], [surface], [overtone]): once per file. */
static enum sec_kind open_single(struct parse *p, enum sec_kind kind, int *seen_line)
{
	if (*seen_line) {
		fail(p, "section [%s] appears twice (first at line %d)", p->sec_name, *seen_line);
		return SEC_BAD;
	}
	*seen_line = p->in.line;
	return kind;
}

static enum sec_kind open_colour(struct parse *p, enum sec_kind kind, const char *word,
				 const char *name)
{
	bool body = kind == SEC_BODY_COLOUR;
	struct grade_colour *list = body ? p->t.body_colour : p->t.overtone;
	struct colour_src *src = body ? p->body_src : p->overtone_src;
	int *count = body ? &p->t.body_colour_count : &p->t.overtone_count;
	struct grade_colour *c;

	if (reserved_name(name)) {
		fail(p, "[%s %s]: '%s' and '%s' are the names given when no colour matches or the "
			"overtone is too weak; choose another", word, name, GRADE_COLOUR_OTHER,
		     GRADE_OVERTONE_NONE);
		return SEC_BAD;
	}
	for (int i = 0; i < *count; i++) {
		if (!strcasecmp(list[i].name, name)) {
			fail(p, "section [%s %s] appears twice (first at line %d)", word, name,
			     src[i].line);
			return SEC_BAD;
		}
	}
	if (*count == GRADE_MAX_COLOURS) {
		fail(p, "more than %d [%s NAME] sections", GRADE_MAX_COLOURS, word);
		return SEC_BAD;
	}
	c = &list[*count];
	memset(c, 0, sizeof(*c));
	memset(&src[*count], 0, sizeof(src[0]));
	snprintf(c->name, sizeof(c->name), "%s", name);
	c->l_min = 0;
	c->l_max = INFINITY;
	c->chroma_min = 0;
	c->chroma_max = INFINITY;
	c->hue_min_deg = 0;
	c->hue_max_deg = 360;
	src[*count].line = p->in.line;
	p->idx = (*count)++;
	return kind;
}

static enum sec_kind open_grade(struct parse *p, const char *name)
{
	struct grade_rule *g;

	for (int i = 0; i < p->t.grade_count; i++) {
		if (!strcasecmp(p->t.grade[i].name, name)) {
			fail(p, "section [grade %s] appears twice (first at line %d)", name,
			     p->grade_src[i].line);
			return SEC_BAD;
		}
	}
	if (p->t.grade_count == GRADE_MAX_GRADES) {
		fail(p, "more than %d [grade NAME] sections", GRADE_MAX_GRADES);
		return SEC_BAD;
	}
	g = &p->t.grade[p->t.grade_count];
	memset(g, 0, sizeof(*g));
	memset(&p->grade_src[p->t.grade_count], 0, sizeof(p->grade_src[0]));
	snprintf(g->name, sizeof(g->name), "%s", name);
	g->luster_worst = -1;
	g->surface_worst = -1;
	p->grade_src[p->t.grade_count].line = p->in.line;
	p->idx = p->t.grade_count++;
	return SEC_GRADE;
}

/* A header "[word]" or "[word NAME]" (already trimmed into p->sec_name). */
static enum sec_kind open_section(struct parse *p)
{
	char word[VALUE_LEN], name[VALUE_LEN];
	size_t wlen = strcspn(p->sec_name, " \t");
	bool named;

	snprintf(word, sizeof(word), "%.*s", (int)wlen, p->sec_name);
	snprintf(name, sizeof(name), "%s", p->sec_name + wlen);
	trim(name);
	named = name[0] != '\0';
	if (!named) {
		if (!strcasecmp(word, "size"))
			return open_single(p, SEC_SIZE, &p->size_line);
		if (!strcasecmp(word, "luster") || !strcasecmp(word, "lustre"))
			return open_single(p, SEC_LUSTER, &p->luster_line);
		if (!strcasecmp(word, "surface"))
			return open_single(p, SEC_SURFACE, &p->surface_line);
		if (!strcasecmp(word, "overtone"))
			return open_single(p, SEC_OVERTONE_SETTINGS, &p->overtone_line);
	}
	if (!strcasecmp(word, "body-colour") || !strcasecmp(word, "body-color") ||
	    !strcasecmp(word, "overtone") || !strcasecmp(word, "grade")) {
		if (!named) {
			fail(p, "[%s] needs a name: [%s NAME]", word, word);
			return SEC_BAD;
		}
		if (strlen(name) >= GRADE_NAME_LEN) {
			fail(p, "[%s %s]: the name is longer than %d characters", word, name,
			     GRADE_NAME_LEN - 1);
			return SEC_BAD;
		}
		if (!strcasecmp(word, "grade"))
			return open_grade(p, name);
		return open_colour(p, !strcasecmp(word, "overtone") ? SEC_OVERTONE : SEC_BODY_COLOUR,
				   word, name);
	}
	fail(p, "unknown section [%s] (size, luster, surface, overtone, body-colour NAME, "
		"overtone NAME, grade NAME)", p->sec_name);
	return SEC_BAD;
}

/* ini_lines' callbacks: a section header opens the section, a bad line fails. */
static void on_section(void *user, const char *name, size_t len)
{
	struct parse *p = user;

	if (len >= sizeof(p->sec_name))
		len = sizeof(p->sec_name) - 1;
	memcpy(p->sec_name, name, len);
	p->sec_name[len] = '\0';
	p->sec = open_section(p);
}

static void on_line_error(void *user, const char *message)
{
	struct parse *p = user;

	fail(p, "%s", message);
}

/* ---- keys -------------------------------------------------------------------------------- */

static int size_key(struct parse *p, const char *name, const char *value)
{
	double v;

	if (strcasecmp(name, "step_mm"))
		return fail(p, "unknown key '%s' in [size] (known: step_mm)", name);
	if (p->step_line)
		return fail(p, "'step_mm' is set twice in [size] (first at line %d)", p->step_line);
	p->step_line = p->in.line;
	if (parse_number(value, false, &v) || !(v > 0) || v > 10)
		return fail(p, "step_mm = '%s' is not a number in (0, 10]", value);
	p->t.size_step_mm = v;
	return 1;
}

static int overtone_settings_key(struct parse *p, const char *name, const char *value)
{
	double v;

	if (strcasecmp(name, "min_chroma"))
		return fail(p, "unknown key '%s' in [overtone] (known: min_chroma)", name);
	if (p->min_chroma_line)
		return fail(p, "'min_chroma' is set twice in [overtone] (first at line %d)",
			    p->min_chroma_line);
	p->min_chroma_line = p->in.line;
	if (parse_number(value, false, &v) || v < 0 || v > 200)
		return fail(p, "min_chroma = '%s' is not a CIELAB chroma in [0, 200]", value);
	p->t.overtone_min_chroma = v;
	return 1;
}

/* One class of [luster] or [surface]: NAME = BOUND, best first, bounds increasing, the last
 * inf. */
static int class_key(struct parse *p, bool luster, const char *name, const char *value)
{
	const char *sec = luster ? "luster" : "surface";
	struct grade_class *list = luster ? p->t.luster : p->t.surface;
	int *count = luster ? &p->t.luster_count : &p->t.surface_count;
	int *lines = luster ? p->luster_lines : p->surface_lines;
	double v;

	if (strlen(name) >= GRADE_NAME_LEN)
		return fail(p, "[%s]: the class name '%s' is longer than %d characters", sec, name,
			    GRADE_NAME_LEN - 1);
	for (int i = 0; i < *count; i++)
		if (!strcasecmp(list[i].name, name))
			return fail(p, "'%s' is set twice in [%s] (first at line %d)", name, sec,
				    lines[i]);
	if (*count == GRADE_MAX_CLASSES)
		return fail(p, "more than %d %s classes", GRADE_MAX_CLASSES, sec);
	if (luster ? parse_number(value, true, &v) || !(v > 0) || (isfinite(v) && v > 10) :
		     parse_number(value, true, &v) || v < 0 || (isfinite(v) && v > 1000))
		return fail(p, "%s = '%s' is not %s or inf", name, value,
			    luster ? "a roughness m in (0, 10]" :
				     "a density in [0, 1000] blemishes per mm²");
	if (*count > 0) {
		const struct grade_class *prev = &list[*count - 1];

		if (isinf(prev->bound))
			return fail(p, "'%s' follows '%s' = inf: only the last %s class may be inf",
				    name, prev->name, sec);
		if (!(v > prev->bound))
			return fail(p, "%s bounds must increase from best to worst: '%s' = %g is "
				       "not above '%s' = %g", sec, name, v, prev->name, prev->bound);
	}
	snprintf(list[*count].name, sizeof(list[0].name), "%s", name);
	list[*count].bound = v;
	lines[*count] = p->in.line;
	(*count)++;
	return 1;
}

static int colour_key(struct parse *p, bool body, const char *name, const char *value)
{
	struct grade_colour *c = body ? &p->t.body_colour[p->idx] : &p->t.overtone[p->idx];
	struct colour_src *src = body ? &p->body_src[p->idx] : &p->overtone_src[p->idx];
	const char *word = body ? "body-colour" : "overtone";
	int *seen;
	double v[2];

	if (!strcasecmp(name, "lightness"))
		seen = &src->lightness_line;
	else if (!strcasecmp(name, "chroma"))
		seen = &src->chroma_line;
	else if (!strcasecmp(name, "hue"))
		seen = &src->hue_line;
	else
		return fail(p, "unknown key '%s' in [%s %s] (known: lightness, chroma, hue)", name,
			    word, c->name);
	if (*seen)
		return fail(p, "'%s' is set twice in [%s %s] (first at line %d)", name, word,
			    c->name, *seen);
	*seen = p->in.line;
	if (seen == &src->hue_line) {
		if (parse_pair(value, false, v) || v[0] < 0 || v[0] > 360 || v[1] < 0 ||
		    v[1] > 360 || v[0] == v[1])
			return fail(p, "hue = '%s' is not FROM, TO: two different angles in [0, 360] "
				       "(FROM > TO wraps through 0)", value);
		c->hue_min_deg = v[0];
		c->hue_max_deg = v[1];
		return 1;
	}
	if (parse_pair(value, true, v) || v[0] < 0 || v[1] < v[0])
		return fail(p, "%s = '%s' is not MIN, MAX with 0 <= MIN <= MAX (MAX may be inf)",
			    name, value);
	if (seen == &src->lightness_line) {
		c->l_min = v[0];
		c->l_max = v[1];
	} else {
		c->chroma_min = v[0];
		c->chroma_max = v[1];
	}
	return 1;
}

static int grade_key(struct parse *p, const char *name, const char *value)
{
	struct grade_rule *g = &p->t.grade[p->idx];
	struct grade_src *src = &p->grade_src[p->idx];
	char buf[VALUE_LEN], *fields[2 * SHAPE_COUNT];
	int n;

	if (!strcasecmp(name, "luster") || !strcasecmp(name, "surface")) {
		bool luster = !strcasecmp(name, "luster");
		int *line = luster ? &src->luster_line : &src->surface_line;

		if (*line)
			return fail(p, "'%s' is set twice in [grade %s] (first at line %d)", name,
				    g->name, *line);
		*line = p->in.line;
		if (!*value)
			return fail(p, "%s: give the worst %s class grade %s allows", name, name,
				    g->name);
		/* resolved at the end, when every class is known */
		snprintf(luster ? src->luster : src->surface, VALUE_LEN, "%s", value);
		return 1;
	}
	if (strcasecmp(name, "shapes"))
		return fail(p, "unknown key '%s' in [grade %s] (known: luster, surface, shapes)",
			    name, g->name);
	if (src->shapes_line)
		return fail(p, "'shapes' is set twice in [grade %s] (first at line %d)", g->name,
			    src->shapes_line);
	src->shapes_line = p->in.line;
	snprintf(buf, sizeof(buf), "%s", value);
	n = split_list(buf, fields, 2 * SHAPE_COUNT);
	if (n < 0)
		return fail(p, "shapes = '%s' is not a comma-separated list of shapes", value);
	for (int i = 0; i < n; i++) {
		int s = shape_from_name(fields[i]);

		if (s < 0)
			return fail(p, "shapes: '%s' is not a shape (round, near-round, oval, button, "
				       "drop, semi-baroque, baroque)", fields[i]);
		if (g->shapes & (1u << s))
			return fail(p, "shapes: '%s' is listed twice", fields[i]);
		g->shapes |= 1u << s;
	}
	return 1;
}

static int on_key(void *user, const char *section, const char *name, const char *raw)
{
	struct parse *p = user;
	char value[VALUE_LEN];

	(void)section; /* check_line tracked it, with its name trimmed and validated */
	if (p->error_line)
		return 0;
	if (p->sec == SEC_NONE)
		return fail(p, "'%s' is outside any section", name);
	if (p->sec == SEC_BAD)
		return 0;
	if (strlen(raw) >= sizeof(value))
		return fail(p, "%s: value longer than %d characters", name, VALUE_LEN - 1);
	strcpy(value, raw);
	strip_hash_comment(value);
	switch (p->sec) {
	case SEC_SIZE:
		return size_key(p, name, value);
	case SEC_LUSTER:
		return class_key(p, true, name, value);
	case SEC_SURFACE:
		return class_key(p, false, name, value);
	case SEC_OVERTONE_SETTINGS:
		return overtone_settings_key(p, name, value);
	case SEC_BODY_COLOUR:
		return colour_key(p, true, name, value);
	case SEC_OVERTONE:
		return colour_key(p, false, name, value);
	case SEC_GRADE:
		return grade_key(p, name, value);
	case SEC_NONE:
	case SEC_BAD:
		break;
	}
	return 0;
}

/* ---- checks of the whole file ------------------------------------------------------------ */

static void check_classes(struct parse *p, bool luster)
{
	const char *sec = luster ? "luster" : "surface";
	const struct grade_class *list = luster ? p->t.luster : p->t.surface;
	int count = luster ? p->t.luster_count : p->t.surface_count;
	int header = luster ? p->luster_line : p->surface_line;
	const int *lines = luster ? p->luster_lines : p->surface_lines;

	if (!header) {
		fail(p, "no [%s] section: the %s classes are missing", sec, sec);
		return;
	}
	if (count == 0) {
		fail_line(p, header, "[%s] has no classes", sec);
		return;
	}
	if (!isinf(list[count - 1].bound)) {
		if (count == 1)
			fail_line(p, lines[0], "the only %s class '%s' must be inf", sec,
				  list[0].name);
		else
			fail_line(p, lines[count - 1],
				  "the last %s class '%s' must be inf: it takes every value above "
				  "'%s'", sec, list[count - 1].name, list[count - 2].name);
	}
}

static int find_class(const struct grade_class *list, int count, const char *name)
{
	for (int i = 0; i < count; i++)
		if (!strcasecmp(list[i].name, name))
			return i;
	return -1;
}

static void class_names(const struct grade_class *list, int count, char *out, size_t len)
{
	size_t n = 0;

	out[0] = '\0';
	for (int i = 0; i < count && n < len; i++)
		n += (size_t)snprintf(out + n, len - n, "%s%s", i ? ", " : "", list[i].name);
}

/* The worst class index a rule allows, with "any" as the worst class. */
static int effective_worst(int worst, int count)
{
	return worst < 0 || worst >= count ? count - 1 : worst;
}

static unsigned effective_shapes(unsigned shapes)
{
	return shapes ? shapes & ALL_SHAPES : ALL_SHAPES;
}

static void check_grades(struct parse *p)
{
	struct grade_table *t = &p->t;
	char names[GRADE_MAX_CLASSES * (GRADE_NAME_LEN + 2)];

	if (t->grade_count == 0) {
		fail(p, "no [grade NAME] sections: at least one grade is needed");
		return;
	}
	for (int i = 0; i < t->grade_count; i++) {
		struct grade_rule *g = &t->grade[i];
		struct grade_src *src = &p->grade_src[i];

		if (src->luster_line) {
			g->luster_worst = find_class(t->luster, t->luster_count, src->luster);
			if (g->luster_worst < 0) {
				class_names(t->luster, t->luster_count, names, sizeof(names));
				fail_line(p, src->luster_line,
					  "grade %s: no luster class '%s' (the classes are %s)",
					  g->name, src->luster, names);
				return;
			}
		}
		if (src->surface_line) {
			g->surface_worst = find_class(t->surface, t->surface_count, src->surface);
			if (g->surface_worst < 0) {
				class_names(t->surface, t->surface_count, names, sizeof(names));
				fail_line(p, src->surface_line,
					  "grade %s: no surface class '%s' (the classes are %s)",
					  g->name, src->surface, names);
				return;
			}
		}
	}
	{
		const struct grade_rule *last = &t->grade[t->grade_count - 1];

		if (effective_worst(last->luster_worst, t->luster_count) != t->luster_count - 1 ||
		    effective_worst(last->surface_worst, t->surface_count) !=
			    t->surface_count - 1 ||
		    effective_shapes(last->shapes) != ALL_SHAPES) {
			fail_line(p, p->grade_src[t->grade_count - 1].line,
				  "the last grade (%s) may not have requirements: it takes every "
				  "pearl the grades above it do not", last->name);
			return;
		}
	}
	/* a grade every pearl of which an earlier grade already takes is a mistake */
	for (int j = 1; j < t->grade_count; j++) {
		const struct grade_rule *b = &t->grade[j];

		for (int i = 0; i < j; i++) {
			const struct grade_rule *a = &t->grade[i];

			if (effective_worst(a->luster_worst, t->luster_count) >=
				    effective_worst(b->luster_worst, t->luster_count) &&
			    effective_worst(a->surface_worst, t->surface_count) >=
				    effective_worst(b->surface_worst, t->surface_count) &&
			    (effective_shapes(a->shapes) & effective_shapes(b->shapes)) ==
				    effective_shapes(b->shapes)) {
				fail_line(p, p->grade_src[j].line,
					  "grade %s is never given: grade %s above it takes every "
					  "pearl it allows", b->name, a->name);
				return;
			}
		}
	}
}

static void check_table(struct parse *p)
{
	check_classes(p, true);
	check_classes(p, false);
	if (p->t.body_colour_count == 0)
		fail(p, "no [body-colour NAME] sections: at least one colour is needed");
	if (p->t.overtone_count == 0)
		fail(p, "no [overtone NAME] sections: at least one overtone is needed");
	if (!p->error_line)
		check_grades(p);
}

int grade_table_load(const char *path, struct grade_table *table, char *err, size_t err_len)
{
	struct parse *p;
	int line, ret;

	if (!path || !table || (!err && err_len)) {
		if (err && err_len)
			snprintf(err, err_len, "grade table: bad arguments");
		return -EINVAL;
	}
	p = calloc(1, sizeof(*p));
	if (!p) {
		snprintf(err, err_len, "%s: out of memory", path);
		return -ENOMEM;
	}
	p->path = path;
	p->in.file = fopen(path, "r");
	p->in.user = p;
	p->in.on_section = on_section;
	p->in.on_error = on_line_error;
	if (!p->in.file) {
		ret = -errno;
		snprintf(err, err_len, "%s: %s", path, strerror(errno));
		free(p);
		return ret;
	}
	snprintf(p->t.path, sizeof(p->t.path), "%s", path);
	p->t.size_step_mm = SIZE_STEP_DEFAULT_MM;
	p->t.overtone_min_chroma = 0;
	line = ini_parse_stream(ini_lines_read, &p->in, on_key, p);
	fclose(p->in.file);
	if (line < 0) {
		snprintf(err, err_len, "%s: out of memory", path);
		free(p);
		return -ENOMEM;
	}
	/* inih's own syntax errors come before any later error of ours */
	if (line > 0 && (!p->error_line || line < p->error_line)) {
		p->error_line = 0;
		fail_line(p, line, "not 'key = value', '[section]' or a comment");
	}
	if (!p->error_line)
		check_table(p);
	if (p->error_line) {
		snprintf(err, err_len, "%s:%d: %s", path, p->error_line, p->error);
		free(p);
		return -EINVAL;
	}
	*table = p->t;
	free(p);
	return 0;
}

/* ---- classification ---------------------------------------------------------------------- */

/* The D65 white, integrated once (it costs tens of microseconds, a classification one). */
static pthread_once_t white_once = PTHREAD_ONCE_INIT;
static double d65_white[3];

static void init_white(void)
{
	colour_d65_white_xyz(d65_white);
}

/* L*, C*ab, h (degrees, [0, 360)) under D65 of a linear sRGB colour. */
static void rgb_to_lch(const double rgb[3], double lch[3])
{
	double xyz[3], lab[3], h;

	pthread_once(&white_once, init_white);
	colour_srgb_linear_to_xyz(rgb, xyz);
	colour_xyz_to_lab(xyz, d65_white, lab);
	h = atan2(lab[2], lab[1]) * (180.0 / M_PI);
	if (h < 0)
		h += 360.0;
	if (h >= 360.0)
		h -= 360.0;
	lch[0] = lab[0];
	lch[1] = hypot(lab[1], lab[2]);
	lch[2] = h;
}

static bool colour_matches(const struct grade_colour *c, const double lch[3])
{
	bool hue_in = c->hue_min_deg <= c->hue_max_deg ?
			      lch[2] >= c->hue_min_deg && lch[2] <= c->hue_max_deg :
			      lch[2] >= c->hue_min_deg || lch[2] <= c->hue_max_deg;

	return lch[0] >= c->l_min && lch[0] <= c->l_max && lch[1] >= c->chroma_min &&
	       lch[1] <= c->chroma_max && hue_in;
}

static void name_colour(const struct grade_colour *list, int count, const double lch[3],
			char out[GRADE_NAME_LEN])
{
	for (int i = 0; i < count; i++) {
		if (colour_matches(&list[i], lch)) {
			snprintf(out, GRADE_NAME_LEN, "%s", list[i].name);
			return;
		}
	}
	snprintf(out, GRADE_NAME_LEN, "%s", GRADE_COLOUR_OTHER);
}

static bool roughness_valid(double m)
{
	return isfinite(m) && m > 0;
}

static bool density_valid(double d)
{
	return isfinite(d) && d >= 0;
}

/* The class of x: the first whose bound is >= x (the bound belongs to the better class). */
static int class_of(const struct grade_class *list, int count, double x)
{
	for (int i = 0; i < count - 1; i++)
		if (x <= list[i].bound)
			return i;
	return count - 1;
}

/* Distance from x to the nearest finite bound of class i, through f (log or identity). */
static double class_margin(const struct grade_class *list, int i, int count, double x,
			   bool log_scale)
{
	double margin = INFINITY;
	double fx = log_scale ? log(x) : x;

	if (i > 0) {
		double lo = log_scale ? log(list[i - 1].bound) : list[i - 1].bound;

		margin = fmin(margin, fabs(fx - lo));
	}
	if (i < count - 1) {
		double hi = log_scale ? log(list[i].bound) : list[i].bound;

		margin = fmin(margin, fabs(hi - fx));
	}
	return margin;
}

static bool rule_admits(const struct grade_rule *g, int luster, int surface,
			enum pearl_shape_class shape)
{
	int s = (int)shape;

	if (g->luster_worst >= 0 && luster > g->luster_worst)
		return false;
	if (g->surface_worst >= 0 && surface > g->surface_worst)
		return false;
	if (g->shapes && (s < 0 || s >= SHAPE_COUNT || !(g->shapes & (1u << s))))
		return false;
	return true;
}

static int grade_of(const struct grade_table *t, int luster, int surface,
		    enum pearl_shape_class shape)
{
	for (int i = 0; i < t->grade_count - 1; i++)
		if (rule_admits(&t->grade[i], luster, surface, shape))
			return i;
	return t->grade_count - 1;
}

void grade_classify(const struct grade_table *table, const struct grade_inputs *in,
		    struct grade_result *out)
{
	double m = in->roughness_m, d = in->blemish_density_per_mm2;

	memset(out, 0, sizeof(*out));
	out->size_mm = isfinite(in->diameter_mm) && in->diameter_mm > 0 ?
			       floor(in->diameter_mm / table->size_step_mm + 1e-9) *
				       table->size_step_mm :
			       NAN;
	out->shape = in->shape;

	rgb_to_lch(in->albedo_rgb, out->body_lch);
	name_colour(table->body_colour, table->body_colour_count, out->body_lch,
		    out->body_colour);
	rgb_to_lch(in->interference_rgb, out->overtone_lch);
	if (out->overtone_lch[1] < table->overtone_min_chroma)
		snprintf(out->overtone, sizeof(out->overtone), "%s", GRADE_OVERTONE_NONE);
	else
		name_colour(table->overtone, table->overtone_count, out->overtone_lch,
			    out->overtone);

	if (roughness_valid(m)) {
		out->luster = class_of(table->luster, table->luster_count, m);
		out->luster_margin =
			class_margin(table->luster, out->luster, table->luster_count, m, true);
	} else {
		out->luster = table->luster_count - 1;
		out->luster_margin = 0;
	}
	if (density_valid(d)) {
		out->surface = class_of(table->surface, table->surface_count, d);
		out->surface_margin =
			class_margin(table->surface, out->surface, table->surface_count, d, false);
	} else {
		out->surface = table->surface_count - 1;
		out->surface_margin = 0;
	}
	out->grade = grade_of(table, out->luster, out->surface, in->shape);
}

/* P(lo < X <= hi) for X ~ N(x, sigma²), sigma > 0 (may be inf); lo may be -inf, hi +inf.
 * Written with erfc on the side of the small tail so that neither end loses digits. */
static double normal_mass(double lo, double hi, double x, double sigma)
{
	double z1 = isinf(lo) ? -INFINITY : (lo - x) / sigma;
	double z2 = isinf(hi) ? INFINITY : (hi - x) / sigma;
	double mass;

	if (z1 >= 0)
		mass = 0.5 * (erfc(z1 / M_SQRT2) - erfc(z2 / M_SQRT2));
	else if (z2 <= 0)
		mass = 0.5 * (erfc(-z2 / M_SQRT2) - erfc(-z1 / M_SQRT2));
	else
		mass = 1.0 - 0.5 * erfc(-z1 / M_SQRT2) - 0.5 * erfc(z2 / M_SQRT2);
	return mass < 0 ? 0 : mass > 1 ? 1 : mass;
}

/* The probability of each class of a list for a parameter (already through log for luster)
 * with a standard error; sigma 0: the class it is in. */
static void class_probabilities(const struct grade_class *list, int count, double x,
				bool log_scale, double sigma, int own, double *prob)
{
	for (int i = 0; i < count; i++) {
		double lo = i == 0 ? -INFINITY : log_scale ? log(list[i - 1].bound) :
							     list[i - 1].bound;
		double hi = i == count - 1 ? INFINITY : log_scale ? log(list[i].bound) :
								  list[i].bound;

		prob[i] = sigma == 0 ? (i == own ? 1.0 : 0.0) : normal_mass(lo, hi, x, sigma);
	}
}

double grade_confidence(const struct grade_table *table, const struct grade_inputs *in,
			double ln_roughness_stderr, double blemish_density_stderr)
{
	struct grade_result r;
	double pl[GRADE_MAX_CLASSES], ps[GRADE_MAX_CLASSES], sum = 0;

	if (!(ln_roughness_stderr >= 0) || !(blemish_density_stderr >= 0) ||
	    !roughness_valid(in->roughness_m) || !density_valid(in->blemish_density_per_mm2))
		return 0;
	grade_classify(table, in, &r);
	class_probabilities(table->luster, table->luster_count, log(in->roughness_m), true,
			    ln_roughness_stderr, r.luster, pl);
	class_probabilities(table->surface, table->surface_count, in->blemish_density_per_mm2,
			    false, blemish_density_stderr, r.surface, ps);
	for (int i = 0; i < table->luster_count; i++)
		for (int j = 0; j < table->surface_count; j++)
			if (grade_of(table, i, j, in->shape) == r.grade)
				sum += pl[i] * ps[j];
	return sum < 0 ? 0 : sum > 1 ? 1 : sum;
}
