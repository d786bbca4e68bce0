/* INI line checks around inih's reader (ini_lines.h). */
#include "ini_lines.h"

#include <string.h>

/* Section headers and indentation. */
static void check_line(struct ini_lines *r, const char *line)
{
	const char *start = line, *q;
	size_t len;

	if (r->line == 1 && !strncmp(start, "\xef\xbb\xbf", 3))
		start += 3; /* a UTF-8 byte-order mark, which inih skips */
	q = start + strspn(start, " \t");
	if (*q == '\0' || *q == '\n' || *q == '\r' || *q == '#' || *q == ';')
		return;
	if (q != start) {
		r->on_error(r->user, "a line may not start with spaces or tabs");
		return;
	}
	if (*q != '[')
		return;
	len = strcspn(q + 1, "]\n");
	if (q[1 + len] != ']')
		return; /* inih reports it as a syntax error */
	q++;
	while (len > 0 && (*q == ' ' || *q == '\t')) {
		q++;
		len--;
	}
	while (len > 0 && (q[len - 1] == ' ' || q[len - 1] == '\t'))
		len--;
	r->on_section(r->user, q, len);
}

char *ini_lines_read(char *str, int num, void *stream)
{
	struct ini_lines *r = stream;
	char *s = fgets(str, num, r->file);
	size_t len;

	if (!s)
		return NULL;
	r->line++;
	len = strlen(s);
	if (len == (size_t)num - 1 && s[len - 1] != '\n' && !feof(r->file)) {
		const char *q = s + strspn(s, " \t");
		int c;

		/* a long comment is fine: drop its tail; anything else is an error */
		while ((c = fgetc(r->file)) != EOF && c != '\n')
			;
		if (*q != '#' && *q != ';') {
			char msg[64];

			snprintf(msg, sizeof(msg), "line longer than %d characters", num - 2);
			r->on_error(r->user, msg);
		}
		return s;
	}
	check_line(r, s);
	return s;
}
