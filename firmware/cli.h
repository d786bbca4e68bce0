/* Shared command-line plumbing: exit codes, option parsing with messages that name the
 * option, and reading input files. */
#ifndef PEARLRIG_CLI_H
#define PEARLRIG_CLI_H

#include <getopt.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

enum pearlrig_exit {
	PEARLRIG_EXIT_OK = 0,
	PEARLRIG_EXIT_FAILED = 1,    /* the job ran and did not succeed */
	PEARLRIG_EXIT_BAD_INPUT = 2, /* options, config, stack files, images */
	PEARLRIG_EXIT_HARDWARE = 3,  /* lights, camera, feeder */
	PEARLRIG_EXIT_INTERNAL = 4,  /* out of memory, a bug */
};

struct pearlrig_command {
	const char *name;
	const char *summary;
	int (*run)(int argc, char **argv);
};

/* "pearlrig <command>: <message>" on stderr. */
void cli_error(const char *command, const char *fmt, ...)
	__attribute__((format(printf, 2, 3)));

/* getopt_long with messages: returns the option value, -1 at the end, or '?' after printing
 * "unknown option" / "option needs a value". optstring must start with ':'. */
int cli_getopt(const char *command, int argc, char **argv, const char *optstring,
	       const struct option *longopts);

/* After option parsing: a stray positional argument is an error ("unexpected argument").
 * Returns 0 or -EINVAL after printing the message. */
int cli_reject_positional(const char *command, int argc, char **argv);

/* Parse a number for `option` within [min, max]; prints a message and returns -EINVAL
 * otherwise. */
int cli_parse_double(const char *command, const char *option, const char *text, double min,
		     double max, double *out);
int cli_parse_int(const char *command, const char *option, const char *text, long min,
		  long max, int *out);
int cli_parse_u64(const char *command, const char *option, const char *text, uint64_t *out);

/* Read a whole text file (at most max_bytes) into a NUL-terminated buffer to free().
 * On failure prints "<option> <path>: <reason>" and returns NULL. */
char *cli_read_text_file(const char *command, const char *option, const char *path,
			 size_t max_bytes);

/* Where tables are cached: $PEARLRIG_CACHE_DIR, $XDG_CACHE_HOME/pearlrig or
 * $HOME/.cache/pearlrig; NULL when none can be named. Writes into buf. */
const char *cli_cache_dir(char *buf, size_t len);

/* Print values as a JSON array, "%.15g" each. */
void cli_print_json_array(const double *values, int count);

/* A JSON string (escaping quote, backslash and control characters; NULL prints null), and a
 * JSON number ("%.6g"; a non-finite value prints null). */
void cli_json_string(FILE *f, const char *s);
void cli_json_number(FILE *f, double v);

#endif
