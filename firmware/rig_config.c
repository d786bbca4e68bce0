/* The rig configuration (rig_config.h). libinih reads through read_line(), which counts lines
 * so every message names file:line; keys are applied as they come, and what needs the whole
 * file (counts that must agree, pattern names in the plan, one LED per channel) is checked at
 * the end against the line that set it. */
#include "rig_config.h"

#include <errno.h>
#include <ini.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <unistd.h>

#include "illuminant.h"
#include "ini_lines.h"

enum section {
	SEC_LIGHTS = 1 << 0,
	SEC_CAMERA = 1 << 1,
	SEC_FEEDER = 1 << 2,
	SEC_GEOMETRY = 1 << 3,
	SEC_PATTERN = 1 << 4,
	SEC_PLAN = 1 << 5,
	SEC_STORAGE = 1 << 6,
	SEC_CALIBRATION = 1 << 7,
	SEC_STATION = 1 << 8,
	SEC_GRADING = 1 << 9,
};

#define SEC_ALL 0x3ff
#define SEC_INCLUDED (SEC_PATTERN | SEC_PLAN)

static const struct {
	const char *name;
	enum section section;
} section_names[] = {
	{ "lights", SEC_LIGHTS }, { "camera", SEC_CAMERA }, { "feeder", SEC_FEEDER },
	{ "geometry", SEC_GEOMETRY }, { "plan", SEC_PLAN }, { "storage", SEC_STORAGE },
	{ "calibration", SEC_CALIBRATION }, { "station", SEC_STATION },
	{ "grading", SEC_GRADING },
};

enum key_kind {
	K_STR,      /* char[size] */
	K_PATH,     /* char[size], relative to the file's directory */
	K_CHOICE,   /* char[size], one of choices */
	K_INT,
	K_UINT,     /* unsigned (a line offset) */
	K_DOUBLE,
	K_BOOL,
	K_U64,
	K_VEC3,
	K_FORMAT,
	K_LINES,    /* lights lines */
	K_ACTIVE_LOW,
	K_BIN_LINES,
	K_SPECTRUM, /* every LED's default spectrum */
	K_STEPS,
	K_INCLUDE,
	K_CAL_FILE, /* [calibration] file */
	K_MEASURE,  /* [plan] measure: a pattern name, resolved at the end */
};

struct rig_key {
	enum section section;
	const char *name;
	enum key_kind kind;
	size_t offset, size;
	double min, max;
	const char *choices;
};

#define F(field) offsetof(struct rig_config, field), sizeof(((struct rig_config *)0)->field)
#define NOF 0, 0

static const struct rig_key rig_keys[] = {
	{ SEC_LIGHTS, "driver", K_CHOICE, F(lights.driver), 0, 0, "gpiod|sim" },
	{ SEC_LIGHTS, "chip", K_STR, F(lights.chip), 0, 0, NULL },
	{ SEC_LIGHTS, "consumer", K_STR, F(lights.consumer), 0, 0, NULL },
	{ SEC_LIGHTS, "channels", K_INT, F(lights.channel_count), 1, HAL_MAX_CHANNELS, NULL },
	{ SEC_LIGHTS, "lines", K_LINES, NOF, 0, 0, NULL },
	{ SEC_LIGHTS, "active_low", K_ACTIVE_LOW, NOF, 0, 0, NULL },
	{ SEC_LIGHTS, "log", K_PATH, F(lights.log_path), 0, 0, NULL },
	{ SEC_LIGHTS, "backlight", K_INT, F(backlight_channel), 0, HAL_MAX_CHANNELS - 1, NULL },
	{ SEC_CAMERA, "driver", K_CHOICE, F(camera.driver), 0, 0, "v4l2|libcamera|sim" },
	{ SEC_CAMERA, "device", K_STR, F(camera.device), 0, 0, NULL },
	{ SEC_CAMERA, "format", K_FORMAT, NOF, 0, 0, NULL },
	{ SEC_CAMERA, "width", K_INT, F(camera.width), 16, 8192, NULL },
	{ SEC_CAMERA, "height", K_INT, F(camera.height), 16, 8192, NULL },
	{ SEC_CAMERA, "buffers", K_INT, F(camera.buffer_count), 1, 32, NULL },
	{ SEC_CAMERA, "bit_depth", K_INT, F(camera.bit_depth), 8, 16, NULL },
	{ SEC_CAMERA, "read_noise_e", K_DOUBLE, F(camera.read_noise_e), 0, 1e4, NULL },
	{ SEC_CAMERA, "full_well_e", K_DOUBLE, F(camera.full_well_e), 1, 1e8, NULL },
	{ SEC_CAMERA, "dark_current_e_per_s", K_DOUBLE, F(camera.dark_current_e_per_s), 0, 1e6,
	  NULL },
	{ SEC_CAMERA, "black_level_dn", K_DOUBLE, F(camera.black_level_dn), 0, 65535, NULL },
	{ SEC_CAMERA, "vignetting", K_DOUBLE, F(camera.vignetting), 0, 1, NULL },
	{ SEC_CAMERA, "bayer", K_BOOL, F(camera.bayer), 0, 0, NULL },
	{ SEC_CAMERA, "seed", K_U64, F(camera.seed), 0, 0, NULL },
	{ SEC_CAMERA, "fault_timeout_rate", K_DOUBLE, F(camera.fault_timeout_rate), 0, 1, NULL },
	{ SEC_CAMERA, "fault_garbage_rate", K_DOUBLE, F(camera.fault_garbage_rate), 0, 1, NULL },
	{ SEC_CAMERA, "fault_vanish_after", K_INT, F(camera.fault_vanish_after), 0, INT_MAX,
	  NULL },
	{ SEC_FEEDER, "driver", K_CHOICE, F(feeder.driver), 0, 0, "gpiod|sim" },
	{ SEC_FEEDER, "chip", K_STR, F(feeder.chip), 0, 0, NULL },
	{ SEC_FEEDER, "consumer", K_STR, F(feeder.consumer), 0, 0, NULL },
	{ SEC_FEEDER, "present_line", K_UINT, F(feeder.present_offset), 0, 65535, NULL },
	{ SEC_FEEDER, "present_active_low", K_BOOL, F(feeder.present_active_low), 0, 0, NULL },
	{ SEC_FEEDER, "bins", K_INT, F(feeder.bin_count), 1, HAL_MAX_BINS, NULL },
	{ SEC_FEEDER, "bin_lines", K_BIN_LINES, NOF, 0, 0, NULL },
	{ SEC_FEEDER, "timeout_ms", K_INT, F(feeder_timeout_ms), 1, 3600000, NULL },
	{ SEC_FEEDER, "seed", K_U64, F(population.seed), 0, 0, NULL },
	{ SEC_FEEDER, "count", K_INT, F(population.count), 0, INT_MAX, NULL },
	{ SEC_FEEDER, "diameter_mm_min", K_DOUBLE, F(population.diameter_mm_min), 0.5, 40, NULL },
	{ SEC_FEEDER, "diameter_mm_max", K_DOUBLE, F(population.diameter_mm_max), 0.5, 40, NULL },
	{ SEC_FEEDER, "aragonite_nm_min", K_DOUBLE, F(population.aragonite_nm_min), 50, 5000,
	  NULL },
	{ SEC_FEEDER, "aragonite_nm_max", K_DOUBLE, F(population.aragonite_nm_max), 50, 5000,
	  NULL },
	{ SEC_FEEDER, "aragonite_nm_step", K_DOUBLE, F(population.aragonite_nm_step), 1, 5000,
	  NULL },
	{ SEC_FEEDER, "off_round_fraction", K_DOUBLE, F(population.off_round_fraction), 0, 1,
	  NULL },
	{ SEC_FEEDER, "blemish_density_max_per_mm2", K_DOUBLE,
	  F(population.blemish_density_max_per_mm2), 0, 10, NULL },
	{ SEC_FEEDER, "position_jitter_mm", K_DOUBLE, F(population.position_jitter_mm), 0, 100,
	  NULL },
	{ SEC_FEEDER, "nacre_periods", K_INT, F(population.nacre_periods), 1, 100000, NULL },
	{ SEC_GEOMETRY, "camera_position_mm", K_VEC3, F(geometry.camera_position_mm), -1e4, 1e4,
	  NULL },
	{ SEC_GEOMETRY, "camera_target_mm", K_VEC3, F(geometry.camera_target_mm), -1e4, 1e4,
	  NULL },
	{ SEC_GEOMETRY, "camera_up", K_VEC3, F(geometry.camera_up), -1e4, 1e4, NULL },
	{ SEC_GEOMETRY, "focal_length_mm", K_DOUBLE, F(geometry.focal_length_mm), 0.1, 1e4,
	  NULL },
	{ SEC_GEOMETRY, "sensor_width_mm", K_DOUBLE, F(geometry.sensor_width_mm), 0.1, 1e3,
	  NULL },
	{ SEC_GEOMETRY, "enclosure_rgb", K_VEC3, F(geometry.enclosure_rgb), 0, 1e3, NULL },
	{ SEC_GEOMETRY, "led_radius_mm", K_DOUBLE, NOF, 0.01, 100, NULL },
	{ SEC_GEOMETRY, "led_power", K_DOUBLE, NOF, 0, 1e12, NULL },
	{ SEC_GEOMETRY, "led_spectrum", K_SPECTRUM, NOF, 0, 0, NULL },
	{ SEC_GEOMETRY, "backlight_rgb", K_VEC3, F(geometry.backlight_rgb), 0, 1e3, NULL },
	{ SEC_PLAN, "steps", K_STEPS, NOF, 0, 0, NULL },
	{ SEC_PLAN, "settle_ms", K_INT, F(settle_ms), 0, 60000, NULL },
	{ SEC_PLAN, "include", K_INCLUDE, NOF, 0, 0, NULL },
	{ SEC_PLAN, "measure", K_MEASURE, NOF, 0, 0, NULL },
	{ SEC_PLAN, "grain_kappa", K_DOUBLE, F(grain_kappa), 0.01, 2, NULL },
	{ SEC_PLAN, "grain_kappa_sd", K_DOUBLE, F(grain_kappa_sd), 0.001, 2, NULL },
	{ SEC_PLAN, "grain_kappa_jpeg_gain", K_DOUBLE, F(grain_kappa_jpeg_gain), 0.001, 100, NULL },
	{ SEC_PLAN, "grain_kappa_jpeg_onset", K_DOUBLE, F(grain_kappa_jpeg_onset), 0.001, 100,
	  NULL },
	{ SEC_STORAGE, "db", K_PATH, F(db_path), 0, 0, NULL },
	{ SEC_STORAGE, "frames_dir", K_PATH, F(frames_dir), 0, 0, NULL },
	{ SEC_CALIBRATION, "file", K_CAL_FILE, F(calibration_path), 0, 0, NULL },
	{ SEC_CALIBRATION, "mm_per_px", K_DOUBLE, F(mm_per_px), 0, 1e3, NULL },
	{ SEC_CALIBRATION, "flat_field", K_PATH, F(flat_field_path), 0, 0, NULL },
	{ SEC_CALIBRATION, "outline", K_STR, F(calibration_outline), 0, 0, NULL },
	{ SEC_STATION, "retries", K_INT, F(retries), 0, 100, NULL },
	{ SEC_STATION, "grab_timeout_ms", K_INT, F(grab_timeout_ms), 1, 600000, NULL },
	{ SEC_GRADING, "table", K_PATH, F(grading.table_path), 0, 0, NULL },
	{ SEC_GRADING, "aragonite_nm_min", K_DOUBLE, F(grading.aragonite_nm_min), 50, 5000, NULL },
	{ SEC_GRADING, "aragonite_nm_max", K_DOUBLE, F(grading.aragonite_nm_max), 50, 5000, NULL },
	{ SEC_GRADING, "aragonite_nm_step", K_DOUBLE, F(grading.aragonite_nm_step), 1, 5000,
	  NULL },
	{ SEC_GRADING, "nacre_periods", K_INT, F(grading.nacre_periods), 1, 100000, NULL },
	{ SEC_GRADING, "responsivity_per_us", K_DOUBLE, F(grading.responsivity_per_us), 1e-12,
	  1e6, NULL },
};

#define KEY_COUNT (sizeof(rig_keys) / sizeof(rig_keys[0]))
#define MAX_SEEN 512
#define LOC_LEN (RIG_PATH_LEN + 16)
#define MAX_INCLUDE_DEPTH 4

/* Where something was set, for checks made at the end: "file:line". */
struct loc {
	char text[LOC_LEN];
};

struct led_state {
	bool set, have_radius, have_power, have_spectrum;
	struct loc loc, override_loc;
	double radius_mm, power;
	struct illuminant spectrum;
};

struct pattern_state {
	struct loc loc;
	int power_count;  /* values in power = (0: none) */
	int max_on;       /* largest channel in on = (-1: none) */
	bool have_on, have_power;
};

struct parse_ctx {
	struct rig_config *cfg;
	char *err;
	size_t err_len;
	bool failed;
	int scope; /* keys may be set once per scope: the config and its plans; calibration */
	int seen_count;
	struct {
		int scope;
		char section[RIG_NAME_LEN + 16];
		char key[RIG_NAME_LEN];
	} seen[MAX_SEEN];
	struct loc channels_loc, lines_loc, active_low_loc, bin_lines_loc, steps_loc;
	struct loc lights_driver_loc, feeder_driver_loc;
	int lines_count, active_low_count, bin_lines_count;
	bool active_low[HAL_MAX_CHANNELS];
	double led_radius_mm, led_power;
	struct illuminant led_spectrum;
	struct led_state leds[HAL_MAX_CHANNELS];
	struct pattern_state patterns[RIG_MAX_PATTERNS];
	char step_names[RIG_MAX_STEPS][RIG_NAME_LEN];
	struct loc backlight_loc, measure_loc;
	char measure_name[RIG_NAME_LEN]; /* "" = not given */
};

/* One file being read: the config, an included plan, or the calibration file. */
struct parse_file {
	struct parse_ctx *ctx;
	struct ini_lines in; /* the file, and the line the reader handed to inih last */
	const char *path;
	char dir[RIG_PATH_LEN];
	unsigned allowed; /* sections this file may hold */
	int depth;
	int error_line;   /* first error in this file (0: none) */
};

static void loc_set(struct loc *loc, const struct parse_file *pf)
{
	snprintf(loc->text, sizeof(loc->text), "%s:%d", pf->path, pf->in.line);
}

/* The first error wins; later ones are ignored. Returns 0 (inih: stop this key). */
static int vfail_at(struct parse_ctx *ctx, const char *where, const char *fmt, va_list ap)
{
	int n;

	if (ctx->failed)
		return 0;
	ctx->failed = true;
	n = snprintf(ctx->err, ctx->err_len, "%s: ", where);
	if (n >= 0 && (size_t)n < ctx->err_len)
		vsnprintf(ctx->err + n, ctx->err_len - (size_t)n, fmt, ap);
	return 0;
}

static int fail_at(struct parse_ctx *ctx, const char *where, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

static int fail_at(struct parse_ctx *ctx, const char *where, const char *fmt, ...)
{
	va_list ap;

	va_start(ap, fmt);
	vfail_at(ctx, where, fmt, ap);
	va_end(ap);
	return 0;
}

/* An error at the line being read. */
static int fail_file(struct parse_file *pf, const char *fmt, ...)
	__attribute__((format(printf, 2, 3)));

static int fail_file(struct parse_file *pf, const char *fmt, ...)
{
	struct loc loc;
	va_list ap;

	loc_set(&loc, pf);
	if (!pf->error_line && !pf->ctx->failed)
		pf->error_line = pf->in.line;
	va_start(ap, fmt);
	vfail_at(pf->ctx, loc.text, fmt, ap);
	va_end(ap);
	return 0;
}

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

static int parse_double(const char *text, double *out)
{
	char *end;

	errno = 0;
	*out = strtod(text, &end);
	return end != text && *end == '\0' && !errno && isfinite(*out) ? 0 : -EINVAL;
}

static int parse_long(const char *text, long *out)
{
	char *end;

	errno = 0;
	*out = strtol(text, &end, 10);
	return end != text && *end == '\0' && !errno ? 0 : -EINVAL;
}

static int parse_bool(const char *text, bool *out)
{
	static const char *const yes[] = { "1", "true", "yes", "on" };
	static const char *const no[] = { "0", "false", "no", "off" };

	for (size_t i = 0; i < 4; i++) {
		if (!strcasecmp(text, yes[i])) {
			*out = true;
			return 0;
		}
		if (!strcasecmp(text, no[i])) {
			*out = false;
			return 0;
		}
	}
	return -EINVAL;
}

/* Split a comma list into trimmed fields (in place). Returns the count, or -EINVAL for an
 * empty field or more than max. */
static int split_list(char *text, char **fields, int max)
{
	int n = 0;
	char *p = text;

	for (;;) {
		char *comma = strchr(p, ',');

		if (comma)
			*comma = '\0';
		if (n == max)
			return -EINVAL;
		trim(p);
		if (!*p)
			return -EINVAL;
		fields[n++] = p;
		if (!comma)
			return n;
		p = comma + 1;
	}
}

static int parse_doubles(const char *text, double *v, int count, double min, double max)
{
	char buf[512], *fields[HAL_MAX_CHANNELS];
	int n;

	if (strlen(text) >= sizeof(buf))
		return -EINVAL;
	strcpy(buf, text);
	n = split_list(buf, fields, count);
	if (n != count)
		return -EINVAL;
	for (int i = 0; i < n; i++)
		if (parse_double(fields[i], &v[i]) || v[i] < min || v[i] > max)
			return -EINVAL;
	return 0;
}

static int parse_spectrum(const char *text, struct illuminant *out)
{
	double peak, fwhm;
	char tail;

	if (!illuminant_from_name(out, text))
		return 0;
	if (sscanf(text, "narrow:%lf:%lf%c", &peak, &fwhm, &tail) == 2 && peak >= 300 &&
	    peak <= 1000 && fwhm >= 1 && fwhm <= 300) {
		*out = illuminant_narrowband(peak, fwhm);
		return 0;
	}
	return -EINVAL;
}

static const char *const format_names[] = {
	[CAMERA_FORMAT_YUYV] = "yuyv",
	[CAMERA_FORMAT_MJPG] = "mjpg",
	[CAMERA_FORMAT_GREY] = "grey",
	[CAMERA_FORMAT_RGB24] = "rgb24",
	[CAMERA_FORMAT_BAYER_RGGB8] = "bayer-rggb8",
	[CAMERA_FORMAT_BAYER_BGGR8] = "bayer-bggr8",
	[CAMERA_FORMAT_BAYER_GRBG8] = "bayer-grbg8",
	[CAMERA_FORMAT_BAYER_GBRG8] = "bayer-gbrg8",
};

const char *rig_format_name(enum camera_pixel_format format)
{
	if ((size_t)format < sizeof(format_names) / sizeof(format_names[0]))
		return format_names[format];
	return "?";
}

int rig_format_from_name(const char *name, enum camera_pixel_format *format)
{
	for (size_t i = 0; i < sizeof(format_names) / sizeof(format_names[0]); i++) {
		if (!strcasecmp(name, format_names[i])) {
			*format = (enum camera_pixel_format)i;
			return 0;
		}
	}
	return -EINVAL;
}

static int choice_ok(const char *choices, const char *value)
{
	size_t len = strlen(value);
	const char *p = choices;

	while (*p) {
		size_t n = strcspn(p, "|");

		if (n == len && !strncmp(p, value, n))
			return 1;
		p += n + (p[n] == '|');
	}
	return 0;
}

/* dir + "/" + value unless value is absolute. */
static int resolve_path(const char *dir, const char *value, char *out, size_t len)
{
	int n;

	if (value[0] == '/' || !dir[0])
		n = snprintf(out, len, "%s", value);
	else
		n = snprintf(out, len, "%s/%s", dir, value);
	return n >= 0 && (size_t)n < len ? 0 : -ENAMETOOLONG;
}

static void dir_of(const char *path, char *dir, size_t len)
{
	const char *slash = strrchr(path, '/');

	if (!slash)
		snprintf(dir, len, ".");
	else if (slash == path)
		snprintf(dir, len, "/");
	else
		snprintf(dir, len, "%.*s", (int)(slash - path), path);
}

/* ---- sections ------------------------------------------------------------------------- */

static bool valid_name(const char *name)
{
	if (!*name || strlen(name) >= RIG_NAME_LEN)
		return false;
	for (const char *p = name; *p; p++)
		if (!((*p >= 'a' && *p <= 'z') || (*p >= 'A' && *p <= 'Z') ||
		      (*p >= '0' && *p <= '9') || *p == '-' || *p == '_' || *p == '.'))
			return false;
	return true;
}

/* The section of a name; *pattern_name points into name for [pattern NAME]. 0 = unknown. */
static enum section section_of(const char *name, const char **pattern_name)
{
	*pattern_name = NULL;
	for (size_t i = 0; i < sizeof(section_names) / sizeof(section_names[0]); i++)
		if (!strcasecmp(name, section_names[i].name))
			return section_names[i].section;
	if (!strncasecmp(name, "pattern", 7) && (name[7] == ' ' || name[7] == '\t')) {
		*pattern_name = name + 7 + strspn(name + 7, " \t");
		return SEC_PATTERN;
	}
	return 0;
}

static int find_pattern(const struct rig_config *cfg, const char *name)
{
	for (int i = 0; i < cfg->pattern_count; i++)
		if (!strcmp(cfg->patterns[i].name, name))
			return i;
	return -1;
}

int rig_config_find_pattern(const struct rig_config *cfg, const char *name)
{
	return find_pattern(cfg, name);
}

/* A section header: known, allowed in this file, and for a pattern a new valid name. */
static void open_section(struct parse_file *pf, const char *name)
{
	struct parse_ctx *ctx = pf->ctx;
	struct rig_config *cfg = ctx->cfg;
	const char *pname;
	enum section sec = section_of(name, &pname);

	if (!sec) {
		fail_file(pf, "unknown section [%s] (lights, camera, feeder, geometry, "
			  "pattern NAME, plan, storage, calibration, station, grading)", name);
		return;
	}
	if (!(sec & pf->allowed)) {
		fail_file(pf, "section [%s] is not allowed in %s", name,
			  pf->allowed == SEC_CALIBRATION ? "a calibration file" :
			  "an included plan (only [pattern NAME] and [plan])");
		return;
	}
	if (sec != SEC_PATTERN)
		return;
	if (!valid_name(pname) || !strcasecmp(pname, "off")) {
		fail_file(pf, "[%s]: a pattern name is letters, digits, '-', '_' or '.' (at most %d, "
			  "not 'off')", name, RIG_NAME_LEN - 1);
		return;
	}
	if (find_pattern(cfg, pname) >= 0) {
		fail_file(pf, "pattern '%s' is defined twice", pname);
		return;
	}
	if (cfg->pattern_count == RIG_MAX_PATTERNS) {
		fail_file(pf, "more than %d patterns", RIG_MAX_PATTERNS);
		return;
	}
	strcpy(cfg->patterns[cfg->pattern_count].name, pname);
	memset(cfg->patterns[cfg->pattern_count].power, 0, sizeof(cfg->patterns[0].power));
	loc_set(&ctx->patterns[cfg->pattern_count].loc, pf);
	ctx->patterns[cfg->pattern_count].max_on = -1;
	cfg->pattern_count++;
}

/* ini_lines' callbacks: a section header opens the section, a bad line fails. */
static void on_section(void *user, const char *name, size_t len)
{
	struct parse_file *pf = user;
	char buf[RIG_NAME_LEN + 16];

	if (len >= sizeof(buf)) {
		fail_file(pf, "section name too long");
		return;
	}
	memcpy(buf, name, len);
	buf[len] = '\0';
	open_section(pf, buf);
}

static void on_line_error(void *user, const char *message)
{
	fail_file(user, "%s", message);
}

/* ---- keys ----------------------------------------------------------------------------- */

static int parse_file_at(struct parse_ctx *ctx, const char *path, unsigned allowed, int depth,
			 const struct loc *from);

static int seen_before(struct parse_ctx *ctx, const char *section, const char *key)
{
	for (int i = 0; i < ctx->seen_count; i++)
		if (ctx->seen[i].scope == ctx->scope && !strcmp(ctx->seen[i].section, section) &&
		    !strcasecmp(ctx->seen[i].key, key))
			return 1;
	if (ctx->seen_count < MAX_SEEN && strlen(section) < sizeof(ctx->seen[0].section) &&
	    strlen(key) < sizeof(ctx->seen[0].key)) {
		ctx->seen[ctx->seen_count].scope = ctx->scope;
		strcpy(ctx->seen[ctx->seen_count].section, section);
		strcpy(ctx->seen[ctx->seen_count].key, key);
		ctx->seen_count++;
	}
	return 0;
}

static int pattern_key(struct parse_file *pf, const char *pname, const char *name,
		       const char *value)
{
	struct parse_ctx *ctx = pf->ctx;
	struct rig_config *cfg = ctx->cfg;
	int idx = find_pattern(cfg, pname);
	struct pattern_state *ps;
	char buf[512], *fields[HAL_MAX_CHANNELS];
	int n;

	if (idx < 0)
		return 0; /* open_section failed and said why */
	ps = &ctx->patterns[idx];
	if (strcasecmp(name, "on") && strcasecmp(name, "power"))
		return fail_file(pf, "unknown key '%s' in [pattern %s] (on, power)", name, pname);
	if (ps->have_on || ps->have_power)
		return fail_file(pf, "[pattern %s] sets its channels twice (give one of on, power)",
				 pname);
	if (strlen(value) >= sizeof(buf))
		return fail_file(pf, "%s: value too long", name);
	strcpy(buf, value);
	if (!strcasecmp(name, "on")) {
		ps->have_on = true;
		if (!*buf || !strcasecmp(buf, "none"))
			return 1;
		n = split_list(buf, fields, HAL_MAX_CHANNELS);
		if (n < 0)
			return fail_file(pf, "on = '%s' is not a list of channel numbers", value);
		for (int i = 0; i < n; i++) {
			long c;

			if (parse_long(fields[i], &c) || c < 0 || c >= HAL_MAX_CHANNELS)
				return fail_file(pf, "on = '%s': '%s' is not a channel in [0, %d]",
						 value, fields[i], HAL_MAX_CHANNELS - 1);
			cfg->patterns[idx].power[c] = 1.0;
			if (c > ps->max_on)
				ps->max_on = (int)c;
		}
		return 1;
	}
	ps->have_power = true;
	n = split_list(buf, fields, HAL_MAX_CHANNELS);
	if (n < 0)
		return fail_file(pf, "power = '%s' is not one number in [0, 1] per channel", value);
	for (int i = 0; i < n; i++) {
		double v;

		if (parse_double(fields[i], &v) || v < 0 || v > 1)
			return fail_file(pf, "power = '%s': '%s' is not a number in [0, 1]", value,
					 fields[i]);
		cfg->patterns[idx].power[i] = v;
	}
	ps->power_count = n;
	return 1;
}

/* led.N, led.N.radius_mm, led.N.power, led.N.spectrum */
static int led_key(struct parse_file *pf, const char *name, const char *value)
{
	struct parse_ctx *ctx = pf->ctx;
	const char *p = name + 4, *what;
	char *end;
	long n;
	struct led_state *led;

	errno = 0;
	n = strtol(p, &end, 10);
	if (end == p || errno || n < 0 || n >= HAL_MAX_CHANNELS || (*end && *end != '.'))
		return fail_file(pf, "'%s': an LED is led.N with N in [0, %d]", name,
				 HAL_MAX_CHANNELS - 1);
	led = &ctx->leds[n];
	what = *end ? end + 1 : "";
	if (!*what) {
		double *pos = ctx->cfg->geometry.leds[n].position_mm;

		if (parse_doubles(value, pos, 3, -1e4, 1e4))
			return fail_file(pf, "%s = '%s' is not X, Y, Z in mm", name, value);
		led->set = true;
		loc_set(&led->loc, pf);
		return 1;
	}
	loc_set(&led->override_loc, pf);
	if (!strcasecmp(what, "radius_mm")) {
		if (parse_double(value, &led->radius_mm) || led->radius_mm < 0.01 ||
		    led->radius_mm > 100)
			return fail_file(pf, "%s = '%s' is not a number in [0.01, 100]", name,
					 value);
		led->have_radius = true;
	} else if (!strcasecmp(what, "power")) {
		if (parse_double(value, &led->power) || led->power < 0 || led->power > 1e12)
			return fail_file(pf, "%s = '%s' is not a number in [0, 1e12]", name, value);
		led->have_power = true;
	} else if (!strcasecmp(what, "spectrum")) {
		if (parse_spectrum(value, &led->spectrum))
			return fail_file(pf, "%s = '%s' is not E, D65, A, LED-B3, LED-B5 or "
					 "narrow:PEAK_NM:FWHM_NM", name, value);
		led->have_spectrum = true;
	} else {
		return fail_file(pf, "unknown key '%s' in [geometry] (led.N, led.N.radius_mm, "
				 "led.N.power, led.N.spectrum)", name);
	}
	return 1;
}

/* A comma list of line offsets into out; the count into *count. */
static int offsets_key(struct parse_file *pf, const char *name, const char *value,
		       unsigned *out, int max, int *count, struct loc *loc)
{
	char buf[512], *fields[HAL_MAX_CHANNELS];
	int n;

	if (strlen(value) >= sizeof(buf))
		return fail_file(pf, "%s: value too long", name);
	strcpy(buf, value);
	n = split_list(buf, fields, max);
	if (n < 0)
		return fail_file(pf, "%s = '%s' is not a comma list of at most %d line offsets",
				 name, value, max);
	for (int i = 0; i < n; i++) {
		long v;

		if (parse_long(fields[i], &v) || v < 0 || v > 65535)
			return fail_file(pf, "%s = '%s': '%s' is not a line offset in [0, 65535]",
					 name, value, fields[i]);
		for (int j = 0; j < i; j++)
			if (out[j] == (unsigned)v)
				return fail_file(pf, "%s = '%s': line %ld is named twice", name,
						 value, v);
		out[i] = (unsigned)v;
	}
	*count = n;
	loc_set(loc, pf);
	return 1;
}

static int steps_key(struct parse_file *pf, const char *value)
{
	struct parse_ctx *ctx = pf->ctx;
	struct rig_config *cfg = ctx->cfg;
	char buf[1024], *fields[RIG_MAX_STEPS + 1];
	int n;

	if (strlen(value) >= sizeof(buf))
		return fail_file(pf, "steps: value too long");
	strcpy(buf, value);
	n = split_list(buf, fields, RIG_MAX_STEPS + 1);
	if (n < 0 || n > RIG_MAX_STEPS)
		return fail_file(pf, "steps = '%s' is not 1 to %d NAME:EXPOSURE_US[:GAIN] items "
				 "separated by commas", value, RIG_MAX_STEPS);
	for (int i = 0; i < n; i++) {
		char *name = fields[i], *exp = strchr(name, ':'), *gain;
		struct rig_step *s = &cfg->steps[i];

		if (!exp)
			return fail_file(pf, "steps: '%s' is not NAME:EXPOSURE_US[:GAIN]", name);
		*exp++ = '\0';
		gain = strchr(exp, ':');
		if (gain)
			*gain++ = '\0';
		trim(name);
		trim(exp);
		if (!valid_name(name))
			return fail_file(pf, "steps: '%s' is not a pattern name", name);
		if (parse_double(exp, &s->exposure_us) || s->exposure_us <= 0 ||
		    s->exposure_us > 1e7)
			return fail_file(pf, "steps: %s: exposure '%s' is not a number of "
					 "microseconds in (0, 1e7]", name, exp);
		s->gain = 1.0;
		if (gain) {
			trim(gain);
			if (parse_double(gain, &s->gain) || s->gain < 0.1 || s->gain > 256)
				return fail_file(pf, "steps: %s: gain '%s' is not a number in "
						 "[0.1, 256]", name, gain);
		}
		strcpy(ctx->step_names[i], name);
		s->pattern = -1;
	}
	cfg->step_count = n;
	loc_set(&ctx->steps_loc, pf);
	return 1;
}

static int apply_key(struct parse_file *pf, const struct rig_key *k, const char *name,
		     const char *value)
{
	struct parse_ctx *ctx = pf->ctx;
	struct rig_config *cfg = ctx->cfg;
	char *field = (char *)cfg + k->offset;
	double d;
	long l;

	switch (k->kind) {
	case K_STR:
		if (strlen(value) >= k->size)
			return fail_file(pf, "%s: at most %zu characters", name, k->size - 1);
		strcpy(field, value);
		return 1;
	case K_CHOICE:
		if (!choice_ok(k->choices, value))
			return fail_file(pf, "%s = '%s' is not one of %s", name, value, k->choices);
		strcpy(field, value);
		if (k->section == SEC_LIGHTS)
			loc_set(&ctx->lights_driver_loc, pf);
		if (k->section == SEC_FEEDER)
			loc_set(&ctx->feeder_driver_loc, pf);
		return 1;
	case K_PATH:
	case K_CAL_FILE:
		if (!*value)
			return fail_file(pf, "%s: an empty path", name);
		if (resolve_path(pf->dir, value, field, k->size))
			return fail_file(pf, "%s: the path '%s' is too long (at most %zu characters "
					 "with the config's directory)", name, value, k->size - 1);
		return 1;
	case K_INT:
	case K_UINT:
		if (parse_long(value, &l) || l < k->min || l > k->max)
			return fail_file(pf, "%s = '%s' is not an integer in [%.0f, %.0f]", name,
					 value, k->min, k->max);
		if (k->kind == K_INT)
			*(int *)(void *)field = (int)l;
		else
			*(unsigned *)(void *)field = (unsigned)l;
		if (k->section == SEC_LIGHTS && !strcmp(k->name, "channels"))
			loc_set(&ctx->channels_loc, pf);
		if (k->section == SEC_LIGHTS && !strcmp(k->name, "backlight"))
			loc_set(&ctx->backlight_loc, pf);
		return 1;
	case K_DOUBLE:
		if (parse_double(value, &d) || d < k->min || d > k->max)
			return fail_file(pf, "%s = '%s' is not a number in [%g, %g]", name, value,
					 k->min, k->max);
		if (!k->size) { /* the LED defaults */
			if (!strcmp(k->name, "led_radius_mm"))
				ctx->led_radius_mm = d;
			else
				ctx->led_power = d;
		} else {
			*(double *)(void *)field = d;
		}
		return 1;
	case K_BOOL:
		if (parse_bool(value, (bool *)(void *)field))
			return fail_file(pf, "%s = '%s' is not 0 or 1", name, value);
		return 1;
	case K_U64: {
		char *end;
		unsigned long long v;

		errno = 0;
		v = strtoull(value, &end, 10);
		if (end == value || *end || errno || value[0] == '-')
			return fail_file(pf, "%s = '%s' is not a non-negative integer", name, value);
		*(uint64_t *)(void *)field = v;
		return 1;
	}
	case K_VEC3:
		if (parse_doubles(value, (double *)(void *)field, 3, k->min, k->max))
			return fail_file(pf, "%s = '%s' is not three comma-separated numbers in "
					 "[%g, %g]", name, value, k->min, k->max);
		return 1;
	case K_FORMAT:
		if (rig_format_from_name(value, &cfg->camera.format))
			return fail_file(pf, "format = '%s' is not yuyv, mjpg, grey, rgb24, "
					 "bayer-rggb8, bayer-bggr8, bayer-grbg8 or bayer-gbrg8",
					 value);
		return 1;
	case K_LINES:
		return offsets_key(pf, name, value, cfg->lights.offsets, HAL_MAX_CHANNELS,
				   &ctx->lines_count, &ctx->lines_loc);
	case K_BIN_LINES:
		return offsets_key(pf, name, value, cfg->feeder.bin_offsets, HAL_MAX_BINS,
				   &ctx->bin_lines_count, &ctx->bin_lines_loc);
	case K_ACTIVE_LOW: {
		char buf[512], *fields[HAL_MAX_CHANNELS];
		int n;

		if (strlen(value) >= sizeof(buf))
			return fail_file(pf, "%s: value too long", name);
		strcpy(buf, value);
		n = split_list(buf, fields, HAL_MAX_CHANNELS);
		for (int i = 0; n > 0 && i < n; i++)
			if (parse_bool(fields[i], &ctx->active_low[i]))
				n = -EINVAL;
		if (n < 0)
			return fail_file(pf, "active_low = '%s' is not one 0/1 or one per channel",
					 value);
		ctx->active_low_count = n;
		loc_set(&ctx->active_low_loc, pf);
		return 1;
	}
	case K_SPECTRUM:
		if (parse_spectrum(value, &ctx->led_spectrum))
			return fail_file(pf, "led_spectrum = '%s' is not E, D65, A, LED-B3, LED-B5 or "
					 "narrow:PEAK_NM:FWHM_NM", value);
		return 1;
	case K_STEPS:
		return steps_key(pf, value);
	case K_MEASURE:
		if (!valid_name(value))
			return fail_file(pf, "measure = '%s' is not a pattern name", value);
		strcpy(ctx->measure_name, value);
		loc_set(&ctx->measure_loc, pf);
		return 1;
	case K_INCLUDE: {
		char path[RIG_PATH_LEN];
		struct loc from;

		if (pf->depth >= MAX_INCLUDE_DEPTH)
			return fail_file(pf, "include: plans nested more than %d deep",
					 MAX_INCLUDE_DEPTH);
		if (!*value || resolve_path(pf->dir, value, path, sizeof(path)))
			return fail_file(pf, "include = '%s': an empty or too long path", value);
		if (!cfg->plan_path[0])
			strcpy(cfg->plan_path, path);
		loc_set(&from, pf);
		parse_file_at(ctx, path, SEC_INCLUDED, pf->depth + 1, &from);
		if (ctx->failed && !pf->error_line)
			pf->error_line = pf->in.line;
		return ctx->failed ? 0 : 1;
	}
	}
	return fail_file(pf, "internal error at '%s'", name);
}

/* The names of section sec's keys into buf, comma-separated; returns their length (at most
 * len − 1). */
static size_t section_keys(enum section sec, char *buf, size_t len)
{
	size_t n = 0;

	buf[0] = '\0';
	for (size_t i = 0; i < KEY_COUNT; i++)
		if (rig_keys[i].section == sec && n < len)
			n += (size_t)snprintf(buf + n, len - n, "%s%s", n ? ", " : "",
					      rig_keys[i].name);
	return n < len ? n : len - 1;
}

/* The grain's κ keys of the fitter's options, which a rig sets in [plan], not [grading]. */
static bool plan_kappa_key(const char *name)
{
	return !strncasecmp(name, "grain_kappa", 11);
}

/* A [grading] key that is none of the grader's own: one of the fitter's options
 * (pearl_fit_option_set), but not the grain's κ, which is the plan's ([plan]). */
static int grading_fit_key(struct parse_file *pf, const char *name, const char *value)
{
	char why[256], known[1024];
	size_t n;
	int ret;

	if (plan_kappa_key(name))
		return fail_file(pf, "%s belongs in [plan]: the grain's kappa is the plan's", name);
	ret = pearl_fit_option_set(&pf->ctx->cfg->grading.fit, name, value, why, sizeof(why));
	if (!ret)
		return 1;
	if (ret != -ENOENT)
		return fail_file(pf, "%s", why);
	n = section_keys(SEC_GRADING, known, sizeof(known));
	for (int i = 0; pearl_fit_option_name(i) && n < sizeof(known); i++)
		if (!plan_kappa_key(pearl_fit_option_name(i)))
			n += (size_t)snprintf(known + n, sizeof(known) - n, ", %s",
					      pearl_fit_option_name(i));
	return fail_file(pf, "unknown key '%s' in [grading] (known: %s)", name, known);
}

static void strip_hash_comment(char *v)
{
	for (char *p = v; *p; p++) {
		if (*p == '#' && (p == v || p[-1] == ' ' || p[-1] == '\t')) {
			*p = '\0';
			break;
		}
	}
	trim(v);
}

static int on_key(void *user, const char *section, const char *name, const char *raw)
{
	struct parse_file *pf = user;
	struct parse_ctx *ctx = pf->ctx;
	const char *pname;
	enum section sec = section_of(section, &pname);
	const struct rig_key *k = NULL;
	char value[1024];

	if (ctx->failed)
		return 0;
	if (!section[0])
		return fail_file(pf, "'%s' is outside any section", name);
	if (!sec || !(sec & pf->allowed))
		return 0; /* check_line said why */
	if (strlen(raw) >= sizeof(value))
		return fail_file(pf, "%s: value too long", name);
	strcpy(value, raw);
	strip_hash_comment(value);
	if (seen_before(ctx, section, name))
		return fail_file(pf, "'%s' is set twice in [%s]", name, section);
	if (sec == SEC_PATTERN)
		return pattern_key(pf, pname, name, value);
	if (sec == SEC_GEOMETRY && !strncasecmp(name, "led.", 4))
		return led_key(pf, name, value);
	for (size_t i = 0; i < KEY_COUNT; i++)
		if (rig_keys[i].section == sec && !strcasecmp(rig_keys[i].name, name))
			k = &rig_keys[i];
	if (!k && sec == SEC_GRADING)
		return grading_fit_key(pf, name, value);
	if (!k) {
		char known[512];

		section_keys(sec, known, sizeof(known));
		return fail_file(pf, "unknown key '%s' in [%s] (known: %s%s)", name, section,
				 known, sec == SEC_GEOMETRY ? ", led.N" : "");
	}
	if (k->kind == K_CAL_FILE && pf->allowed == SEC_CALIBRATION)
		return fail_file(pf, "a calibration file may not name another");
	return apply_key(pf, k, name, value);
}

/* Read one file into ctx. from: where it was included from (NULL for the top). */
static int parse_file_at(struct parse_ctx *ctx, const char *path, unsigned allowed, int depth,
			 const struct loc *from)
{
	struct parse_file pf = { .ctx = ctx, .path = path, .allowed = allowed, .depth = depth };
	int line;

	pf.in.file = fopen(path, "r");
	pf.in.user = &pf;
	pf.in.on_section = on_section;
	pf.in.on_error = on_line_error;
	if (!pf.in.file) {
		int ret = -errno;

		if (from)
			fail_at(ctx, from->text, "include '%s': %s", path, strerror(-ret));
		else
			fail_at(ctx, path, "%s", strerror(-ret));
		return ret;
	}
	dir_of(path, pf.dir, sizeof(pf.dir));
	line = ini_parse_stream(ini_lines_read, &pf.in, on_key, &pf);
	fclose(pf.in.file);
	if (line < 0)
		return fail_at(ctx, path, "out of memory"), -ENOMEM;
	/* inih's own syntax errors come before any later error of ours */
	if (line > 0 && (!pf.error_line || line < pf.error_line)) {
		struct loc loc;

		snprintf(loc.text, sizeof(loc.text), "%s:%d", path, line);
		ctx->failed = false;
		fail_at(ctx, loc.text, "not 'key = value', '[section]' or a comment");
	}
	return ctx->failed ? -EINVAL : 0;
}

/* ---- the whole file --------------------------------------------------------------------- */

/* The simulator's defaults (sim/sim_world.h) for the camera, geometry and population, so a
 * minimal file describes the default simulated rig; the gpiod and v4l2 fields get the usual
 * names. */
void rig_config_default(struct rig_config *cfg)
{
	memset(cfg, 0, sizeof(*cfg));
	strcpy(cfg->lights.driver, "sim");
	strcpy(cfg->lights.chip, "gpiochip0");
	strcpy(cfg->lights.consumer, "pearlrig");
	sim_camera_config_default(&cfg->camera);
	strcpy(cfg->camera.device, "/dev/video0");
	strcpy(cfg->feeder.driver, "sim");
	strcpy(cfg->feeder.chip, "gpiochip0");
	strcpy(cfg->feeder.consumer, "pearlrig-feeder");
	cfg->feeder.bin_count = 2;
	cfg->feeder_timeout_ms = 10000;
	sim_geometry_default(&cfg->geometry);
	sim_population_default(&cfg->population);
	cfg->feeder.seed = cfg->population.seed;
	cfg->feeder.population = cfg->population.count;
	cfg->settle_ms = 2;
	cfg->retries = 2;
	cfg->grab_timeout_ms = 1000;
	cfg->backlight_channel = -1;
	cfg->measure_step = 0;
	cfg->colour_step = 0;
	/* [grading]: the fitter's nacre bank spans the sim population's default range with a
	 * margin; the fitter's options its own defaults; the rest 0 = the defaults
	 * firmware/grader.c documents */
	pearl_fit_options_default(&cfg->grading.fit);
	cfg->grading.aragonite_nm_min = 280;
	cfg->grading.aragonite_nm_max = 440;
	cfg->grading.aragonite_nm_step = 10;
}

bool rig_config_pattern_is_silhouette(const struct rig_config *cfg, int pattern)
{
	const int bl = cfg->backlight_channel;

	return pattern >= 0 && pattern < cfg->pattern_count && bl >= 0 &&
	       bl < HAL_MAX_CHANNELS && cfg->patterns[pattern].power[bl] > 0;
}

bool rig_config_pattern_is_front_lit(const struct rig_config *cfg, int pattern)
{
	if (pattern < 0 || pattern >= cfg->pattern_count ||
	    rig_config_pattern_is_silhouette(cfg, pattern))
		return false;
	for (int c = 0; c < HAL_MAX_CHANNELS; c++)
		if (c != cfg->backlight_channel && cfg->patterns[pattern].power[c] > 0)
			return true;
	return false;
}

bool rig_config_measures_silhouette(const struct rig_config *cfg)
{
	return cfg->measure_step >= 0 && cfg->measure_step < cfg->step_count &&
	       rig_config_pattern_is_silhouette(cfg, cfg->steps[cfg->measure_step].pattern);
}

int rig_config_place_measuring_steps(struct rig_config *cfg, int measure_pattern)
{
	cfg->measure_step = 0;
	if (measure_pattern >= 0) {
		int i;

		for (i = 0; i < cfg->step_count; i++)
			if (cfg->steps[i].pattern == measure_pattern)
				break;
		if (i == cfg->step_count)
			return -ENOENT;
		cfg->measure_step = i;
	} else {
		for (int i = 0; i < cfg->step_count; i++)
			if (rig_config_pattern_is_silhouette(cfg, cfg->steps[i].pattern)) {
				cfg->measure_step = i;
				break;
			}
	}
	cfg->colour_step = cfg->measure_step;
	if (!rig_config_measures_silhouette(cfg))
		return 0;
	for (int i = 0; i < cfg->step_count; i++)
		if (rig_config_pattern_is_front_lit(cfg, cfg->steps[i].pattern)) {
			cfg->colour_step = i;
			return 0;
		}
	return -EINVAL;
}

/* [plan] measure, named or not, placed (rig_config_place_measuring_steps), its errors said
 * against the line. */
static int measuring_steps(struct parse_ctx *ctx)
{
	struct rig_config *cfg = ctx->cfg;
	const char *name = ctx->measure_name;
	int p = name[0] ? find_pattern(cfg, name) : -1, ret;

	if (name[0] && p < 0)
		ret = -ENOENT;
	else
		ret = rig_config_place_measuring_steps(cfg, p);
	if (ret == -ENOENT)
		return fail_at(ctx, ctx->measure_loc.text, "measure = %s: no step of the "
			       "plan uses pattern %s (steps = ... %s:EXPOSURE_US ...)", name,
			       name, name), -EINVAL;
	if (ret)
		return fail_at(ctx, name[0] ? ctx->measure_loc.text : ctx->steps_loc.text,
			       "the outline is measured in the silhouette step %s, but no step "
			       "is front-lit (an LED on, the backlight off) to take the colour "
			       "and highlights from",
			       cfg->patterns[cfg->steps[cfg->measure_step].pattern].name), -EINVAL;
	return 0;
}

static int finish(struct parse_ctx *ctx)
{
	struct rig_config *cfg = ctx->cfg;
	bool sim_optics = !strcmp(cfg->lights.driver, "sim") || !strcmp(cfg->camera.driver, "sim");
	const int bl = cfg->backlight_channel; /* -1: none */
	int leds = 0, channels;

	for (int i = 0; i < HAL_MAX_CHANNELS; i++)
		if (ctx->leds[i].set)
			leds = i + 1;
	/* the default ring fills channels 0..3; a backlight is then channel 4 */
	if (!leds && (bl < 0 || bl >= cfg->geometry.led_count) &&
	    (!cfg->lights.channel_count ||
	     cfg->lights.channel_count - (bl >= 0) == cfg->geometry.led_count)) {
		/* no led.N at all: the default ring (sim_geometry_default) */
		leds = cfg->geometry.led_count;
		for (int i = 0; i < leds; i++) {
			ctx->leds[i].set = true;
			snprintf(ctx->leds[i].loc.text, sizeof(ctx->leds[i].loc.text), "%s",
				 cfg->path);
		}
	}
	if (!cfg->lights.channel_count) {
		cfg->lights.channel_count = leds ? leds : ctx->lines_count;
		if (bl >= cfg->lights.channel_count)
			cfg->lights.channel_count = bl + 1;
	}
	channels = cfg->lights.channel_count;
	if (!channels)
		return fail_at(ctx, cfg->path, "[lights] channels is not set (nor any [geometry] "
			       "led.N or [lights] lines)"), -EINVAL;
	if (ctx->lines_count && ctx->lines_count != channels)
		return fail_at(ctx, ctx->lines_loc.text, "lines names %d lines for %d channels",
			       ctx->lines_count, channels), -EINVAL;
	if (!strcmp(cfg->lights.driver, "gpiod") && !ctx->lines_count)
		return fail_at(ctx, ctx->lights_driver_loc.text[0] ? ctx->lights_driver_loc.text :
			       cfg->path, "[lights] driver gpiod needs lines = one offset per "
			       "channel"), -EINVAL;
	if (ctx->active_low_count > 1 && ctx->active_low_count != channels)
		return fail_at(ctx, ctx->active_low_loc.text, "active_low has %d values for %d "
			       "channels (give one for all, or one per channel)",
			       ctx->active_low_count, channels), -EINVAL;
	for (int i = 0; i < channels; i++)
		cfg->lights.active_low[i] = ctx->active_low[ctx->active_low_count > 1 ? i : 0];
	if (bl >= channels)
		return fail_at(ctx, ctx->backlight_loc.text, "backlight = %d: the light bank has "
			       "channels 0..%d", bl, channels - 1), -EINVAL;

	for (int i = 0; i < HAL_MAX_CHANNELS; i++) {
		struct led_state *led = &ctx->leds[i];
		struct sim_led *out = &cfg->geometry.leds[i];

		if (led->set && i >= channels)
			return fail_at(ctx, led->loc.text, "led.%d: the light bank has channels "
				       "0..%d", i, channels - 1), -EINVAL;
		if (i == bl) {
			if (led->set || led->have_radius || led->have_power || led->have_spectrum)
				return fail_at(ctx, led->set ? led->loc.text :
					       led->override_loc.text, "led.%d: channel %d is the "
					       "backlight ([lights] backlight = %d), not an LED", i, i,
					       bl), -EINVAL;
			memset(out, 0, sizeof(*out)); /* no LED: nothing to render */
			continue;
		}
		if (!led->set && (led->have_radius || led->have_power || led->have_spectrum))
			return fail_at(ctx, led->override_loc.text, "led.%d.*: led.%d = X, Y, Z is "
				       "not given", i, i), -EINVAL;
		if (i < channels && !led->set && sim_optics)
			return fail_at(ctx, cfg->path, "[geometry] led.%d = X, Y, Z is missing "
				       "(the simulator needs a position for each of the %d channels)",
				       i, channels), -EINVAL;
		out->radius_mm = led->have_radius ? led->radius_mm : ctx->led_radius_mm;
		out->power = led->have_power ? led->power : ctx->led_power;
		out->spectrum = led->have_spectrum ? led->spectrum : ctx->led_spectrum;
	}
	cfg->geometry.led_count = channels;
	cfg->geometry.backlight = bl >= 0;
	cfg->geometry.backlight_channel = bl >= 0 ? bl : 0;

	if (ctx->bin_lines_count && ctx->bin_lines_count != cfg->feeder.bin_count)
		return fail_at(ctx, ctx->bin_lines_loc.text, "bin_lines names %d lines for %d bins",
			       ctx->bin_lines_count, cfg->feeder.bin_count), -EINVAL;
	if (!strcmp(cfg->feeder.driver, "gpiod") && !ctx->bin_lines_count)
		return fail_at(ctx, ctx->feeder_driver_loc.text[0] ? ctx->feeder_driver_loc.text :
			       cfg->path, "[feeder] driver gpiod needs bin_lines = one offset per "
			       "bin"), -EINVAL;
	if (cfg->population.diameter_mm_min > cfg->population.diameter_mm_max)
		return fail_at(ctx, cfg->path, "[feeder] diameter_mm_min %g > diameter_mm_max %g",
			       cfg->population.diameter_mm_min, cfg->population.diameter_mm_max),
		       -EINVAL;
	if (cfg->population.aragonite_nm_min > cfg->population.aragonite_nm_max)
		return fail_at(ctx, cfg->path, "[feeder] aragonite_nm_min %g > aragonite_nm_max "
			       "%g", cfg->population.aragonite_nm_min,
			       cfg->population.aragonite_nm_max), -EINVAL;
	cfg->feeder.seed = cfg->population.seed;
	cfg->feeder.population = cfg->population.count;

	for (int i = 0; i < cfg->pattern_count; i++) {
		struct pattern_state *ps = &ctx->patterns[i];

		if (ps->have_power && ps->power_count != channels)
			return fail_at(ctx, ps->loc.text, "[pattern %s]: power has %d values for %d "
				       "channels", cfg->patterns[i].name, ps->power_count, channels),
			       -EINVAL;
		if (ps->max_on >= channels)
			return fail_at(ctx, ps->loc.text, "[pattern %s]: channel %d is not in the "
				       "light bank (0..%d)", cfg->patterns[i].name, ps->max_on,
				       channels - 1), -EINVAL;
	}
	for (int i = 0; i < cfg->step_count; i++) {
		cfg->steps[i].pattern = find_pattern(cfg, ctx->step_names[i]);
		if (cfg->steps[i].pattern < 0) {
			char known[512] = "";
			size_t n = 0;

			for (int j = 0; j < cfg->pattern_count && n < sizeof(known); j++)
				n += (size_t)snprintf(known + n, sizeof(known) - n, "%s%s",
						      j ? ", " : "", cfg->patterns[j].name);
			return fail_at(ctx, ctx->steps_loc.text, "steps: no [pattern %s] (patterns: "
				       "%s)", ctx->step_names[i], n ? known : "none"), -EINVAL;
		}
	}
	return measuring_steps(ctx);
}

int rig_config_load(const char *path, struct rig_config *cfg, char *err, size_t err_len)
{
	struct parse_ctx *ctx = calloc(1, sizeof(*ctx));
	int ret;

	if (!ctx) {
		snprintf(err, err_len, "%s: out of memory", path);
		return -ENOMEM;
	}
	rig_config_default(cfg);
	ctx->cfg = cfg;
	ctx->err = err;
	ctx->err_len = err_len;
	ctx->led_radius_mm = cfg->geometry.leds[0].radius_mm;
	ctx->led_power = cfg->geometry.leds[0].power;
	ctx->led_spectrum = cfg->geometry.leds[0].spectrum;
	if (strlen(path) >= sizeof(cfg->path)) {
		snprintf(err, err_len, "%.200s...: path too long", path);
		ret = -ENAMETOOLONG;
		goto out_free;
	}
	strcpy(cfg->path, path);
	ret = parse_file_at(ctx, path, SEC_ALL, 0, NULL);
	if (ret)
		goto out_free;
	ret = finish(ctx);
	if (ret)
		goto out_free;
	if (cfg->calibration_path[0] && access(cfg->calibration_path, F_OK) == 0) {
		ctx->scope++;
		ret = parse_file_at(ctx, cfg->calibration_path, SEC_CALIBRATION, 0, NULL);
		if (ret)
			goto out_free;
		cfg->calibration_loaded = true;
	}
out_free:
	free(ctx);
	return ret;
}

bool rig_config_uses_sim(const struct rig_config *cfg)
{
	return !strcmp(cfg->lights.driver, "sim") || !strcmp(cfg->camera.driver, "sim") ||
	       !strcmp(cfg->feeder.driver, "sim");
}

bool rig_config_all_sim(const struct rig_config *cfg)
{
	return !strcmp(cfg->lights.driver, "sim") && !strcmp(cfg->camera.driver, "sim") &&
	       !strcmp(cfg->feeder.driver, "sim");
}

int rig_config_write_calibration(const char *path, double mm_per_px, const char *flat_field_path,
				 char *err, size_t err_len)
{
	return rig_config_write_calibration_outline(path, mm_per_px, flat_field_path, NULL, err,
						    err_len);
}

int rig_config_write_calibration_outline(const char *path, double mm_per_px,
					 const char *flat_field_path, const char *outline,
					 char *err, size_t err_len)
{
	char tmp[RIG_PATH_LEN + 16], dir[RIG_PATH_LEN];
	const char *ff = flat_field_path;
	size_t dlen;
	FILE *f;
	int ret;

	if (snprintf(tmp, sizeof(tmp), "%s.tmp", path) >= (int)sizeof(tmp)) {
		snprintf(err, err_len, "%s: path too long", path);
		return -ENAMETOOLONG;
	}
	dir_of(path, dir, sizeof(dir));
	dlen = strlen(dir);
	if (ff && !strncmp(ff, dir, dlen) && ff[dlen] == '/' && !strchr(ff + dlen + 1, '/'))
		ff += dlen + 1;
	f = fopen(tmp, "w");
	if (!f) {
		ret = -errno;
		snprintf(err, err_len, "%s: %s", tmp, strerror(errno));
		return ret;
	}
	fprintf(f, "# Written by pearlrig calibrate; the station reads it through the rig "
		   "config's [calibration] file.\n[calibration]\nmm_per_px = %.9g\n", mm_per_px);
	if (ff && *ff)
		fprintf(f, "flat_field = %s\n", ff);
	if (outline && *outline)
		fprintf(f, "outline = %s\n", outline);
	if (fflush(f) || fsync(fileno(f))) {
		ret = -errno;
		fclose(f);
		goto out_unlink;
	}
	if (fclose(f)) {
		ret = -errno;
		goto out_unlink;
	}
	if (rename(tmp, path)) {
		ret = -errno;
		goto out_unlink;
	}
	return 0;
out_unlink:
	snprintf(err, err_len, "%s: %s", path, strerror(-ret));
	unlink(tmp);
	return ret;
}
