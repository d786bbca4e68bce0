/* Reading an INI file through inih's ini_parse_stream with the checks inih does not make: the
 * number of the line being read (for messages), indentation (inih would take an indented line
 * as a continuation of the last value), section headers as they are read (empty sections
 * too, which inih never reports), and over-long lines (a long comment's tail is dropped;
 * anything else that long is an error). grade_table.c and rig_config.c read through it. */
#ifndef PEARLRIG_INI_LINES_H
#define PEARLRIG_INI_LINES_H

#include <stddef.h>
#include <stdio.h>

struct ini_lines {
	FILE *file;
	int line;   /* the line handed to inih last, from 1 */
	void *user; /* passed to the callbacks */
	/* a section header [name]: name (not NUL-terminated) trimmed of spaces and tabs */
	void (*on_section)(void *user, const char *name, size_t len);
	/* a line inih would misread: the message says what */
	void (*on_error)(void *user, const char *message);
};

/* ini_parse_stream's reader: stream is a struct ini_lines. */
char *ini_lines_read(char *str, int num, void *stream);

#endif
