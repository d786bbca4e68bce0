#include "cli.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void cli_error(const char *command, const char *fmt, ...)
{
	va_list ap;

	fprintf(stderr, "pearlrig %s: ", command);
	va_start(ap, fmt);
	vfprintf(stderr, fmt, ap);
	va_end(ap);
	fputc('\n', stderr);
}

int cli_getopt(const char *command, int argc, char **argv, const char *optstring,
	       const struct option *longopts)
{
	int c;

	opterr = 0;
	c = getopt_long(argc, argv, optstring, longopts, NULL);
	if (c == '?') {
		if (optopt)
			cli_error(command, "unknown option '-%c' (see --help)", optopt);
		else
			cli_error(command, "unknown option '%s' (see --help)", argv[optind - 1]);
		return '?';
	}
	if (c == ':') {
		cli_error(command, "option '%s' needs a value (see --help)", argv[optind - 1]);
		return '?';
	}
	return c;
}

int cli_reject_positional(const char *command, int argc, char **argv)
{
	if (optind >= argc)
		return 0;
	cli_error(command, "unexpected argument '%s' (see --help)", argv[optind]);
	return -EINVAL;
}

int cli_parse_double(const char *command, const char *option, const char *text, double min,
		     double max, double *out)
{
	char *end;
	double v;

	errno = 0;
	v = strtod(text, &end);
	if (end == text || *end != '\0' || errno == ERANGE || !isfinite(v)) {
		cli_error(command, "%s: '%s' is not a number", option, text);
		return -EINVAL;
	}
	if (v < min || v > max) {
		cli_error(command, "%s: %s is out of range [%g, %g]", option, text, min, max);
		return -EINVAL;
	}
	*out = v;
	return 0;
}

int cli_parse_int(const char *command, const char *option, const char *text, long min,
		  long max, int *out)
{
	char *end;
	long v;

	errno = 0;
	v = strtol(text, &end, 10);
	if (end == text || *end != '\0' || errno == ERANGE) {
		cli_error(command, "%s: '%s' is not an integer", option, text);
		return -EINVAL;
	}
	if (v < min || v > max) {
		cli_error(command, "%s: %s is out of range [%ld, %ld]", option, text, min, max);
		return -EINVAL;
	}
	*out = (int)v;
	return 0;
}

int cli_parse_u64(const char *command, const char *option, const char *text, uint64_t *out)
{
	char *end;
	unsigned long long v;

	errno = 0;
	v = strtoull(text, &end, 0);
	if (end == text || *end != '\0' || errno == ERANGE || text[0] == '-') {
		cli_error(command, "%s: '%s' is not a non-negative integer", option, text);
		return -EINVAL;
	}
	*out = v;
	return 0;
}

char *cli_read_text_file(const char *command, const char *option, const char *path,
			 size_t max_bytes)
{
	FILE *f = fopen(path, "rb");
	char *buf = NULL;
	size_t len = 0, cap = 0;

	if (!f) {
		cli_error(command, "%s %s: %s", option, path, strerror(errno));
		return NULL;
	}
	for (;;) {
		size_t n;

		if (len + 4096 + 1 > cap) {
			char *grown;

			cap = cap ? 2 * cap : 8192;
			grown = realloc(buf, cap);
			if (!grown) {
				cli_error(command, "%s %s: out of memory", option, path);
				goto out_fail;
			}
			buf = grown;
		}
		n = fread(buf + len, 1, 4096, f);
		len += n;
		if (len > max_bytes) {
			cli_error(command, "%s %s: larger than %zu bytes", option, path, max_bytes);
			goto out_fail;
		}
		if (n < 4096)
			break;
	}
	if (ferror(f)) {
		cli_error(command, "%s %s: read error", option, path);
		goto out_fail;
	}
	if (memchr(buf, '\0', len)) {
		cli_error(command, "%s %s: not a text file (contains NUL bytes)", option, path);
		goto out_fail;
	}
	buf[len] = '\0';
	fclose(f);
	return buf;
out_fail:
	free(buf);
	fclose(f);
	return NULL;
}

const char *cli_cache_dir(char *buf, size_t len)
{
	const char *dir = getenv("PEARLRIG_CACHE_DIR");
	int n;

	if (dir && *dir)
		n = snprintf(buf, len, "%s", dir);
	else if ((dir = getenv("XDG_CACHE_HOME")) && *dir)
		n = snprintf(buf, len, "%s/pearlrig", dir);
	else if ((dir = getenv("HOME")) && *dir)
		n = snprintf(buf, len, "%s/.cache/pearlrig", dir);
	else
		return NULL;
	return n > 0 && (size_t)n < len ? buf : NULL;
}

void cli_print_json_array(const double *values, int count)
{
	putchar('[');
	for (int i = 0; i < count; i++)
		printf("%s%.15g", i ? "," : "", values[i]);
	putchar(']');
}

void cli_json_string(FILE *f, const char *s)
{
	if (!s) {
		fputs("null", f);
		return;
	}
	fputc('"', f);
	for (; *s; s++) {
		unsigned char c = (unsigned char)*s;

		if (c == '"' || c == '\\')
			fprintf(f, "\\%c", c);
		else if (c < 0x20)
			fprintf(f, "\\u%04x", c);
		else
			fputc(c, f);
	}
	fputc('"', f);
}

void cli_json_number(FILE *f, double v)
{
	if (isfinite(v))
		fprintf(f, "%.6g", v);
	else
		fputs("null", f);
}
