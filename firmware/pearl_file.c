#include "pearl_file.h"

#include <errno.h>
#include <ini.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "pearl_preset.h"
#include "render_controls.h"

enum key_kind { KEY_DOUBLE, KEY_INT, KEY_SEED, KEY_VEC3, KEY_PRESET, KEY_SHAPE, KEY_ORIENTATION };
enum key_target { TARGET_PEARL, TARGET_NACRE, TARGET_BLUR, TARGET_CONTROLS, TARGET_NONE };

struct pearl_key {
	const char *section;
	const char *name;
	enum key_kind kind;
	enum key_target target;
	size_t offset;
	void (*control)(struct render_scene *scene, double value); /* TARGET_CONTROLS */
	double min, max;
};

#define PEARL(field) TARGET_PEARL, offsetof(struct render_pearl, field), NULL
#define NACRE(field) TARGET_NACRE, offsetof(struct nacre, field), NULL
#define BLUR(field) TARGET_BLUR, offsetof(struct render_blur, field), NULL
#define CONTROL(apply) TARGET_CONTROLS, 0, apply

static const struct pearl_key pearl_keys[] = {
	{ "pearl", "preset", KEY_PRESET, TARGET_NONE, 0, NULL, 0, 0 },
	{ "pearl", "diameter_mm", KEY_DOUBLE, PEARL(diameter_mm), 0.5, 40.0 },
	{ "pearl", "body_color", KEY_VEC3, PEARL(body_rgb), 0.0, 1.0 },
	{ "pearl", "seed", KEY_SEED, PEARL(seed), 0, 0 },
	{ "pearl", "shape", KEY_SHAPE, PEARL(shape), 0, 0 },
	{ "pearl", "axis_ratio", KEY_DOUBLE, PEARL(axis_ratio), 0.3, 3.0 },
	{ "pearl", "taper", KEY_DOUBLE, PEARL(taper), -0.3, 0.3 },
	{ "pearl", "relief_amplitude", KEY_DOUBLE, PEARL(relief_amplitude), 0.0, 0.25 },
	{ "pearl", "relief_seed", KEY_SEED, PEARL(relief_seed), 0, 0 },
	{ "pearl", "position_mm", KEY_VEC3, PEARL(position_mm), -1000.0, 1000.0 },
	{ "pearl", "orientation", KEY_ORIENTATION, PEARL(orientation), -360.0, 360.0 },
	{ "controls", "depth", KEY_DOUBLE, CONTROL(render_control_depth), 0.0, 1.0 },
	{ "controls", "luster", KEY_DOUBLE, CONTROL(render_control_luster), 0.0, 1.0 },
	{ "controls", "grain", KEY_DOUBLE, CONTROL(render_control_grain), 0.0, 1.0 },
	{ "nacre", "aragonite_index", KEY_DOUBLE, NACRE(aragonite_index), 1.0, 3.0 },
	{ "nacre", "aragonite_nm", KEY_DOUBLE, NACRE(aragonite_nm), 50.0, 5000.0 },
	{ "nacre", "aragonite_jitter_nm", KEY_DOUBLE, NACRE(aragonite_jitter_nm), 0.0, 1000.0 },
	{ "nacre", "organic_index", KEY_DOUBLE, NACRE(organic_index), 1.0, 3.0 },
	{ "nacre", "organic_nm", KEY_DOUBLE, NACRE(organic_nm), 0.0, 1000.0 },
	{ "nacre", "organic_jitter_nm", KEY_DOUBLE, NACRE(organic_jitter_nm), 0.0, 1000.0 },
	{ "nacre", "periods", KEY_INT, NACRE(periods), 1, 100000 },
	{ "nacre", "nucleus_index", KEY_DOUBLE, NACRE(nucleus_index), 1.0, 3.0 },
	{ "surface", "roughness_m", KEY_DOUBLE, PEARL(roughness_m), 0.005, 1.0 },
	{ "surface", "grain_strength", KEY_DOUBLE, PEARL(grain_strength), 0.0, 0.5 },
	{ "surface", "grain_size_mm", KEY_DOUBLE, PEARL(grain_size_mm), 0.01, 10.0 },
	{ "surface", "grain_sheen", KEY_DOUBLE, PEARL(grain_sheen), 0.0, 1.0 },
	{ "surface", "blemish_density_per_mm2", KEY_DOUBLE, PEARL(blemish_density_per_mm2), 0.0,
	  10.0 },
	{ "surface", "blemish_radius_mm", KEY_DOUBLE, PEARL(blemish_radius_mm), 0.005, 5.0 },
	{ "surface", "blemish_albedo", KEY_DOUBLE, PEARL(blemish_albedo), 0.0, 1.0 },
	{ "appearance", "diffuse_strength", KEY_DOUBLE, PEARL(diffuse_strength), 0.0, 10.0 },
	{ "appearance", "interference_strength", KEY_DOUBLE, PEARL(interference_strength), 0.0,
	  10.0 },
	{ "appearance", "highlight_strength", KEY_DOUBLE, PEARL(highlight_strength), 0.0, 10.0 },
	{ "appearance", "mirror_strength", KEY_DOUBLE, PEARL(mirror_strength), 0.0, 10.0 },
	{ "blur", "layers", KEY_INT, BLUR(layers), 1, 32 },
	{ "blur", "growth", KEY_DOUBLE, BLUR(growth), 0.0, 20.0 },
	{ "blur", "decay", KEY_DOUBLE, BLUR(decay), 0.01, 10.0 },
	{ "blur", "strength", KEY_DOUBLE, BLUR(strength), 0.0, 10.0 },
};

#define KEY_COUNT (sizeof(pearl_keys) / sizeof(pearl_keys[0]))
#define MAX_ENTRIES 256
#define VALUE_MAX 200

struct entry {
	const struct pearl_key *key;
	int line;
	char value[VALUE_MAX];
};

struct parse_state {
	FILE *file;
	int line;          /* the line the reader handed to inih last */
	int error_line;    /* first error found by the handler */
	char error[256];
	int count;
	struct entry entries[MAX_ENTRIES];
};

static int fail(struct parse_state *st, const char *fmt, const char *a, const char *b)
{
	if (!st->error_line) {
		st->error_line = st->line;
		snprintf(st->error, sizeof(st->error), fmt, a, b);
	}
	return 0;
}

static int known_section(const char *name, size_t len)
{
	for (size_t i = 0; i < KEY_COUNT; i++)
		if (strlen(pearl_keys[i].section) == len &&
		    strncasecmp(name, pearl_keys[i].section, len) == 0)
			return 1;
	return 0;
}

/* Checks inih cannot make as built: a section header is known on its own line (inih only
 * reports keys), and no line is indented (inih would take it as a continuation). */
static void check_line(struct parse_state *st, const char *line)
{
	const char *p = line + strspn(line, " \t");
	char name[64];

	if (*p == '\0' || *p == '\n' || *p == '\r' || *p == '#' || *p == ';')
		return;
	if (p != line) {
		fail(st, "a line may not start with spaces or tabs%s%s", "", "");
		return;
	}
	if (*p == '[') {
		size_t len = strcspn(p + 1, "]");

		if (p[1 + len] == ']' && !known_section(p + 1, len)) {
			snprintf(name, sizeof(name), "%.*s", (int)(len < 60 ? len : 60), p + 1);
			fail(st, "unknown section [%s]%s", name, "");
		}
	}
}

/* inih reads through this so the handler knows which line it is on. */
static char *read_line(char *str, int num, void *stream)
{
	struct parse_state *st = stream;
	char *s = fgets(str, num, st->file);

	if (s) {
		st->line++;
		check_line(st, s);
	}
	return s;
}

static int on_key(void *user, const char *section, const char *name, const char *value)
{
	struct parse_state *st = user;
	const struct pearl_key *key = NULL;
	int known_section = 0;

	for (size_t i = 0; i < KEY_COUNT; i++) {
		if (strcasecmp(section, pearl_keys[i].section) != 0)
			continue;
		known_section = 1;
		if (strcasecmp(name, pearl_keys[i].name) == 0)
			key = &pearl_keys[i];
	}
	if (!known_section)
		return fail(st, "unknown section [%s]%s", section, "");
	if (!key)
		return fail(st, "unknown key '%s' in [%s]", name, section);
	for (int i = 0; i < st->count; i++)
		if (st->entries[i].key == key)
			return fail(st, "'%s' is set twice in [%s]", name, section);
	if (st->count == MAX_ENTRIES || strlen(value) >= VALUE_MAX)
		return fail(st, "too many keys or a value too long at '%s'%s", name, "");
	st->entries[st->count].key = key;
	st->entries[st->count].line = st->line;
	strcpy(st->entries[st->count].value, value);
	st->count++;
	return 1;
}

static int parse_number(const char *text, double *out)
{
	char *end;

	errno = 0;
	*out = strtod(text, &end);
	while (*end == ' ' || *end == '\t')
		end++;
	return end != text && *end == '\0' && errno == 0 && isfinite(*out) ? 0 : -EINVAL;
}

/* Exactly `count` comma-separated numbers in [min, max]; an empty field is an error. */
static int parse_numbers(const char *text, double *v, int count, double min, double max)
{
	const char *p = text;

	for (int n = 0; n < count; n++) {
		char field_text[VALUE_MAX];
		size_t len = strcspn(p, ",");

		if (len >= sizeof(field_text))
			return -EINVAL;
		memcpy(field_text, p, len);
		field_text[len] = '\0';
		if (parse_number(field_text + strspn(field_text, " \t"), &v[n]) || v[n] < min ||
		    v[n] > max)
			return -EINVAL;
		if (p[len] == '\0')
			return n == count - 1 ? 0 : -EINVAL;
		p += len + 1;
	}
	return -EINVAL; /* more fields than wanted */
}

/* Set one key; message into err on failure. */
static int apply_entry(const struct entry *e, struct render_scene *scene, struct nacre *nacre,
		       char *err, size_t err_len)
{
	const struct pearl_key *k = e->key;
	double control_value;
	void *base = k->target == TARGET_PEARL ? (void *)&scene->pearl :
		     k->target == TARGET_NACRE ? (void *)nacre :
		     k->target == TARGET_BLUR ? (void *)&scene->blur : (void *)&control_value;
	char *field = (char *)base + k->offset;
	double v[3];

	switch (k->kind) {
	case KEY_PRESET:
		if (pearl_preset_apply(e->value, scene, nacre) == 0)
			return 0;
		snprintf(err, err_len, "unknown preset '%s' (see pearlrig render --help)", e->value);
		return -EINVAL;
	case KEY_SEED: {
		char *end;
		unsigned long long s;

		errno = 0;
		s = strtoull(e->value, &end, 10);
		if (end == e->value || *end || errno || e->value[0] == '-') {
			snprintf(err, err_len, "%s = '%s' is not a non-negative integer", k->name,
				 e->value);
			return -EINVAL;
		}
		*(uint64_t *)(void *)field = s;
		return 0;
	}
	case KEY_VEC3:
	case KEY_ORIENTATION: {
		int want = k->kind == KEY_VEC3 ? 3 : 4;
		double axis_angle[4];

		if (parse_numbers(e->value, axis_angle, want, k->min, k->max)) {
			snprintf(err, err_len, "%s = '%s' is not %s", k->name, e->value,
				 k->kind == KEY_VEC3 ? "three comma-separated numbers" :
				 "AXIS_X, AXIS_Y, AXIS_Z, ANGLE_DEG");
			return -EINVAL;
		}
		if (k->kind == KEY_VEC3) {
			memcpy(field, axis_angle, 3 * sizeof(double));
			return 0;
		}
		if (axis_angle[0] == 0 && axis_angle[1] == 0 && axis_angle[2] == 0) {
			snprintf(err, err_len, "%s: the rotation axis is zero", k->name);
			return -EINVAL;
		}
		render_rotation_axis_angle(axis_angle, axis_angle[3], scene->pearl.orientation);
		return 0;
	}
	case KEY_SHAPE: {
		static const struct { const char *name; enum render_shape shape; } shapes[] = {
			{ "round", RENDER_SHAPE_SPHERE }, { "sphere", RENDER_SHAPE_SPHERE },
			{ "oval", RENDER_SHAPE_OVAL }, { "button", RENDER_SHAPE_BUTTON },
			{ "drop", RENDER_SHAPE_DROP }, { "baroque", RENDER_SHAPE_BAROQUE },
		};

		for (size_t i = 0; i < sizeof(shapes) / sizeof(shapes[0]); i++) {
			if (strcasecmp(e->value, shapes[i].name) == 0) {
				scene->pearl.shape = shapes[i].shape;
				return 0;
			}
		}
		snprintf(err, err_len, "shape = '%s' is not round, oval, button, drop or baroque",
			 e->value);
		return -EINVAL;
	}
	case KEY_DOUBLE:
	case KEY_INT:
		if (parse_number(e->value, &v[0]) || v[0] < k->min || v[0] > k->max ||
		    (k->kind == KEY_INT && v[0] != floor(v[0]))) {
			snprintf(err, err_len, "%s = '%s' is not %s in [%g, %g]", k->name, e->value,
				 k->kind == KEY_INT ? "an integer" : "a number", k->min, k->max);
			return -EINVAL;
		}
		if (k->kind == KEY_INT)
			*(int *)(void *)field = (int)v[0];
		else
			*(double *)(void *)field = v[0];
		if (k->control)
			k->control(scene, control_value);
		return 0;
	}
	return -EINVAL;
}

int pearl_file_load(const char *path, struct render_scene *scene, struct nacre *nacre,
		    char *err, size_t err_len)
{
	struct parse_state *st = calloc(1, sizeof(*st));
	int ret, line;
	char what[256];

	if (!st) {
		snprintf(err, err_len, "%s: out of memory", path);
		return -ENOMEM;
	}
	st->file = fopen(path, "r");
	if (!st->file) {
		ret = -errno;
		snprintf(err, err_len, "%s: %s", path, strerror(errno));
		goto out_free;
	}
	line = ini_parse_stream(read_line, st, on_key, st);
	fclose(st->file);
	if (line == 0 && st->error_line)
		line = st->error_line; /* found by check_line, which inih does not hear of */
	if (line != 0) {
		ret = line < 0 ? -ENOMEM : -EINVAL;
		if (st->error_line && st->error_line <= line)
			snprintf(err, err_len, "%s:%d: %s", path, st->error_line, st->error);
		else
			snprintf(err, err_len, "%s:%d: not 'key = value', '[section]' or a comment",
				 path, line);
		goto out_free;
	}
	/* preset, then controls, then the physical keys: explicit parameters win */
	for (int pass = 0; pass < 3; pass++) {
		for (int i = 0; i < st->count; i++) {
			const struct entry *e = &st->entries[i];
			int order = e->key->kind == KEY_PRESET ? 0 :
				    e->key->target == TARGET_CONTROLS ? 1 : 2;

			if (order != pass)
				continue;
			ret = apply_entry(e, scene, nacre, what, sizeof(what));
			if (ret) {
				snprintf(err, err_len, "%s:%d: %s", path, e->line, what);
				goto out_free;
			}
		}
	}
	ret = 0;
out_free:
	free(st);
	return ret;
}
