/* The libgpiod v1.6 fake: see fake_gpiod.h for the model. Signatures come from <gpiod.h> so
 * the compiler checks them against the real library. */
#include <gpiod.h>

#include "fake_gpiod.h"

#include <ctype.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define FAKE_EVENT_QUEUE 16 /* as the kernel's per-request fifo */
#define FAKE_SCHEDULED 16
#define FAKE_HANDLES 16

struct fake_line_model {
	int level;
	unsigned changes, pulses;
	int64_t rise_ns, last_pulse_ns;
	bool busy;
	char busy_consumer[32];
	struct gpiod_line *owner; /* the program's handle holding it */
	struct fake_gpiod_line_info last; /* how it was last requested */
};

struct fake_chip_model {
	char name[32], label[32];
	unsigned num_lines;
	int open_error;
	struct fake_line_model lines[FAKE_GPIOD_MAX_LINES];
};

struct fake_scheduled {
	bool used;
	int chip;
	unsigned offset;
	int level;
	int64_t due_ns;
};

struct gpiod_chip {
	int index;
	struct gpiod_line *lines[FAKE_GPIOD_MAX_LINES];
};

struct gpiod_line {
	struct gpiod_chip *chip;
	unsigned offset;
	bool requested;
	unsigned request_id;
	int request_type;
	int flags;
	char consumer[32];
	struct gpiod_line_event events[FAKE_EVENT_QUEUE];
	unsigned ev_head, ev_count;
};

static struct {
	int chip_count;
	struct fake_chip_model chips[FAKE_GPIOD_MAX_CHIPS];
	struct fake_scheduled scheduled[FAKE_SCHEDULED];
	struct gpiod_chip *handles[FAKE_HANDLES];
	int fail[FAKE_GPIOD_CALL_KINDS];
	unsigned next_request_id;
	struct fake_gpiod_stats stats;
} fake;

static void fake_die(const char *what)
{
	fprintf(stderr, "fake_gpiod: %s\n", what);
	abort();
}

static int64_t fake_now_ns(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

static void fake_sleep_until(int64_t t_ns)
{
	int64_t left = t_ns - fake_now_ns();
	struct timespec ts;

	if (left <= 0)
		return;
	ts.tv_sec = (time_t)(left / 1000000000);
	ts.tv_nsec = (long)(left % 1000000000);
	while (nanosleep(&ts, &ts) && errno == EINTR)
		;
}

/* true (and errno set) when the test asked this call to fail */
static bool fake_failing(enum fake_gpiod_call call)
{
	if (!fake.fail[call])
		return false;
	errno = fake.fail[call];
	fake.fail[call] = 0;
	return true;
}

static struct fake_chip_model *model_chip(int chip)
{
	if (chip < 0 || chip >= fake.chip_count)
		fake_die("no such chip");
	return &fake.chips[chip];
}

static struct fake_line_model *model_line(int chip, unsigned offset)
{
	struct fake_chip_model *c = model_chip(chip);

	if (offset >= c->num_lines)
		fake_die("no such line");
	return &c->lines[offset];
}

static struct fake_line_model *line_model(struct gpiod_line *line)
{
	return &fake.chips[line->chip->index].lines[line->offset];
}

static void model_set_level(struct fake_line_model *m, int level)
{
	int64_t t = fake_now_ns();

	level = level ? 1 : 0;
	if (level == m->level)
		return;
	m->changes++;
	if (level) {
		m->rise_ns = t;
	} else {
		m->pulses++;
		m->last_pulse_ns = t - m->rise_ns;
	}
	m->level = level;
}

static bool line_active_low(const struct gpiod_line *line)
{
	return line->flags & GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW;
}

static bool line_is_events(const struct gpiod_line *line)
{
	return line->request_type == GPIOD_LINE_REQUEST_EVENT_RISING_EDGE ||
	       line->request_type == GPIOD_LINE_REQUEST_EVENT_FALLING_EDGE ||
	       line->request_type == GPIOD_LINE_REQUEST_EVENT_BOTH_EDGES;
}

static void input_change(int chip, unsigned offset, int level)
{
	struct fake_line_model *m = model_line(chip, offset);
	struct gpiod_line *line = m->owner;
	int old = m->level;
	struct timespec ts;
	int type;

	model_set_level(m, level);
	if (!line || !line_is_events(line) || old == m->level)
		return;
	/* logical edge, as the kernel reports it for an active-low line */
	type = (m->level ^ line_active_low(line)) ? GPIOD_LINE_EVENT_RISING_EDGE
						  : GPIOD_LINE_EVENT_FALLING_EDGE;
	if ((line->request_type == GPIOD_LINE_REQUEST_EVENT_RISING_EDGE &&
	     type != GPIOD_LINE_EVENT_RISING_EDGE) ||
	    (line->request_type == GPIOD_LINE_REQUEST_EVENT_FALLING_EDGE &&
	     type != GPIOD_LINE_EVENT_FALLING_EDGE))
		return;
	if (line->ev_count == FAKE_EVENT_QUEUE)
		return; /* the kernel drops events when its fifo is full */
	clock_gettime(CLOCK_MONOTONIC, &ts);
	line->events[(line->ev_head + line->ev_count) % FAKE_EVENT_QUEUE] =
		(struct gpiod_line_event){ .ts = ts, .event_type = type };
	line->ev_count++;
}

/* apply scheduled input changes that are due, earliest first */
static void apply_due(void)
{
	int64_t now = fake_now_ns();

	for (;;) {
		struct fake_scheduled *first = NULL;

		for (int i = 0; i < FAKE_SCHEDULED; i++) {
			struct fake_scheduled *s = &fake.scheduled[i];

			if (s->used && s->due_ns <= now && (!first || s->due_ns < first->due_ns))
				first = s;
		}
		if (!first)
			return;
		first->used = false;
		input_change(first->chip, first->offset, first->level);
	}
}

/* ---- the test's side ------------------------------------------------------------------ */

void fake_gpiod_reset(void)
{
	for (int i = 0; i < FAKE_HANDLES; i++) {
		struct gpiod_chip *chip = fake.handles[i];

		if (!chip)
			continue;
		for (int l = 0; l < FAKE_GPIOD_MAX_LINES; l++)
			free(chip->lines[l]);
		free(chip);
	}
	memset(&fake, 0, sizeof(fake));
}

int fake_gpiod_add_chip(const char *name, const char *label, unsigned num_lines)
{
	struct fake_chip_model *c;

	if (fake.chip_count == FAKE_GPIOD_MAX_CHIPS || num_lines > FAKE_GPIOD_MAX_LINES)
		fake_die("too many chips or lines");
	c = &fake.chips[fake.chip_count];
	memset(c, 0, sizeof(*c));
	snprintf(c->name, sizeof(c->name), "%s", name);
	snprintf(c->label, sizeof(c->label), "%s", label);
	c->num_lines = num_lines;
	return fake.chip_count++;
}

void fake_gpiod_chip_open_error(int chip, int err)
{
	model_chip(chip)->open_error = err;
}

void fake_gpiod_set_busy(int chip, unsigned offset, const char *consumer)
{
	struct fake_line_model *m = model_line(chip, offset);

	m->busy = consumer != NULL;
	snprintf(m->busy_consumer, sizeof(m->busy_consumer), "%s", consumer ? consumer : "");
}

void fake_gpiod_set_input(int chip, unsigned offset, int level)
{
	input_change(chip, offset, level);
}

void fake_gpiod_schedule_input(int chip, unsigned offset, int level, int delay_ms)
{
	model_line(chip, offset);
	for (int i = 0; i < FAKE_SCHEDULED; i++) {
		struct fake_scheduled *s = &fake.scheduled[i];

		if (s->used)
			continue;
		*s = (struct fake_scheduled){
			.used = true, .chip = chip, .offset = offset, .level = level,
			.due_ns = fake_now_ns() + (int64_t)delay_ms * 1000000,
		};
		return;
	}
	fake_die("too many scheduled inputs");
}

void fake_gpiod_fail_next(enum fake_gpiod_call call, int err)
{
	fake.fail[call] = err;
}

struct fake_gpiod_line_info fake_gpiod_line(int chip, unsigned offset)
{
	struct fake_line_model *m = model_line(chip, offset);
	struct fake_gpiod_line_info info = m->last;

	info.level = m->level;
	info.changes = m->changes;
	info.pulses = m->pulses;
	info.last_pulse_ns = m->last_pulse_ns;
	info.requested = m->owner != NULL;
	if (!info.requested)
		info.consumer[0] = '\0';
	return info;
}

struct fake_gpiod_stats fake_gpiod_stats(void)
{
	return fake.stats;
}

/* ---- libgpiod: chips ------------------------------------------------------------------- */

static struct gpiod_chip *chip_open_index(int index)
{
	struct gpiod_chip *chip;
	int slot;

	if (index < 0) {
		errno = ENOENT;
		return NULL;
	}
	if (fake.chips[index].open_error) {
		errno = fake.chips[index].open_error;
		return NULL;
	}
	for (slot = 0; slot < FAKE_HANDLES && fake.handles[slot]; slot++)
		;
	if (slot == FAKE_HANDLES)
		fake_die("too many open chip handles");
	chip = calloc(1, sizeof(*chip));
	if (!chip) {
		errno = ENOMEM;
		return NULL;
	}
	chip->index = index;
	fake.handles[slot] = chip;
	fake.stats.chip_opens++;
	fake.stats.chips_held++;
	return chip;
}

static int chip_find(const char *what, const char *s)
{
	for (int i = 0; i < fake.chip_count; i++) {
		const struct fake_chip_model *c = &fake.chips[i];
		char path[64];

		snprintf(path, sizeof(path), "/dev/%s", c->name);
		if (!strcmp(what, "label") ? !strcmp(c->label, s)
		    : !strcmp(what, "path") ? !strcmp(path, s)
					    : !strcmp(c->name, s))
			return i;
	}
	return -1;
}

static bool is_uint(const char *s)
{
	for (; *s && isdigit((unsigned char)*s); s++)
		;
	return *s == '\0';
}

/* libgpiod 1.6.3: a number opens /dev/gpiochipN; otherwise the label is tried first, then a
 * /dev/ path or a name. */
struct gpiod_chip *gpiod_chip_open_lookup(const char *descr)
{
	char name[32];
	int index;

	if (fake_failing(FAKE_GPIOD_CHIP_OPEN))
		return NULL;
	if (is_uint(descr)) {
		snprintf(name, sizeof(name), "gpiochip%lu", strtoul(descr, NULL, 10));
		return chip_open_index(chip_find("name", name));
	}
	index = chip_find("label", descr);
	if (index < 0)
		index = chip_find(strncmp(descr, "/dev/", 5) ? "name" : "path", descr);
	return chip_open_index(index);
}

static void line_release(struct gpiod_line *line, bool by_close)
{
	if (!line->requested)
		return;
	line_model(line)->owner = NULL;
	line->requested = false;
	line->ev_count = 0;
	fake.stats.lines_held--;
	if (by_close)
		fake.stats.released_by_close++;
	else
		fake.stats.lines_released++;
}

/* as libgpiod: closing a chip releases its lines and frees their handles */
void gpiod_chip_close(struct gpiod_chip *chip)
{
	if (!chip)
		fake_die("gpiod_chip_close(NULL)");
	for (int slot = 0; slot < FAKE_HANDLES; slot++)
		if (fake.handles[slot] == chip)
			fake.handles[slot] = NULL;
	for (int l = 0; l < FAKE_GPIOD_MAX_LINES; l++) {
		if (!chip->lines[l])
			continue;
		line_release(chip->lines[l], true);
		free(chip->lines[l]);
	}
	free(chip);
	fake.stats.chip_closes++;
	fake.stats.chips_held--;
}

const char *gpiod_chip_name(struct gpiod_chip *chip)
{
	return fake.chips[chip->index].name;
}

unsigned int gpiod_chip_num_lines(struct gpiod_chip *chip)
{
	return fake.chips[chip->index].num_lines;
}

struct gpiod_line *gpiod_chip_get_line(struct gpiod_chip *chip, unsigned int offset)
{
	struct gpiod_line *line;

	if (offset >= gpiod_chip_num_lines(chip)) {
		errno = EINVAL;
		return NULL;
	}
	if (chip->lines[offset])
		return chip->lines[offset];
	line = calloc(1, sizeof(*line));
	if (!line) {
		errno = ENOMEM;
		return NULL;
	}
	line->chip = chip;
	line->offset = offset;
	chip->lines[offset] = line;
	return line;
}

/* ---- libgpiod: line info ------------------------------------------------------------------ */

/* the fake's line info is always current, so there is nothing to refresh */
int gpiod_line_update(struct gpiod_line *line)
{
	(void)line;
	return 0;
}

bool gpiod_line_is_used(struct gpiod_line *line)
{
	struct fake_line_model *m = line_model(line);

	return m->owner || m->busy;
}

const char *gpiod_line_consumer(struct gpiod_line *line)
{
	struct fake_line_model *m = line_model(line);

	if (m->owner)
		return m->owner->consumer;
	return m->busy && m->busy_consumer[0] ? m->busy_consumer : NULL;
}

/* ---- libgpiod: requests ----------------------------------------------------------------- */

static int request_lines(struct gpiod_line **lines, unsigned n,
			 const struct gpiod_line_request_config *config, const int *default_vals)
{
	bool output = config->request_type == GPIOD_LINE_REQUEST_DIRECTION_OUTPUT;
	bool events;
	unsigned id;

	if (fake_failing(FAKE_GPIOD_REQUEST))
		return -1;
	if (n == 0 || n > GPIOD_LINE_BULK_MAX_LINES) {
		errno = EINVAL;
		return -1;
	}
	for (unsigned i = 0; i < n; i++) {
		if (lines[i]->chip != lines[0]->chip) {
			errno = EINVAL;
			return -1;
		}
		/* requested through this handle (libgpiod) or held by anyone (the kernel) */
		if (lines[i]->requested || gpiod_line_is_used(lines[i])) {
			errno = EBUSY;
			return -1;
		}
	}
	id = ++fake.next_request_id;
	for (unsigned i = 0; i < n; i++) {
		struct gpiod_line *line = lines[i];
		struct fake_line_model *m = line_model(line);

		line->requested = true;
		line->request_id = id;
		line->request_type = config->request_type;
		line->flags = config->flags;
		line->ev_count = 0;
		snprintf(line->consumer, sizeof(line->consumer), "%s",
			 config->consumer ? config->consumer : "");
		m->owner = line;
		events = line_is_events(line);
		m->last = (struct fake_gpiod_line_info){
			.output = output, .events = events, .active_low = line_active_low(line),
		};
		snprintf(m->last.consumer, sizeof(m->last.consumer), "%s", line->consumer);
		if (output)
			model_set_level(m, (default_vals && default_vals[i] ? 1 : 0) ^
					   line_active_low(line));
	}
	fake.stats.requests++;
	fake.stats.lines_requested += n;
	fake.stats.lines_held += n;
	return 0;
}

int gpiod_line_request_bulk(struct gpiod_line_bulk *bulk,
			    const struct gpiod_line_request_config *config,
			    const int *default_vals)
{
	return request_lines(bulk->lines, bulk->num_lines, config, default_vals);
}

int gpiod_line_request_both_edges_events_flags(struct gpiod_line *line, const char *consumer,
					       int flags)
{
	struct gpiod_line_request_config config = {
		.consumer = consumer,
		.request_type = GPIOD_LINE_REQUEST_EVENT_BOTH_EDGES,
		.flags = flags,
	};

	return request_lines(&line, 1, &config, NULL);
}

void gpiod_line_release(struct gpiod_line *line)
{
	line_release(line, false);
}

void gpiod_line_release_bulk(struct gpiod_line_bulk *bulk)
{
	for (unsigned i = 0; i < bulk->num_lines; i++)
		line_release(bulk->lines[i], false);
}

/* ---- libgpiod: values ------------------------------------------------------------------- */

/* libgpiod writes a bulk through its first line's request: the lines must share it */
static bool bulk_one_request(struct gpiod_line_bulk *bulk)
{
	if (bulk->num_lines == 0) {
		errno = EINVAL;
		return false;
	}
	for (unsigned i = 0; i < bulk->num_lines; i++) {
		if (!bulk->lines[i]->requested) {
			errno = EPERM;
			return false;
		}
		if (bulk->lines[i]->request_id != bulk->lines[0]->request_id)
			fake_die("a bulk mixes lines of different requests (libgpiod would write "
				 "them all through the first line's request)");
	}
	return true;
}

int gpiod_line_set_value_bulk(struct gpiod_line_bulk *bulk, const int *values)
{
	if (fake_failing(FAKE_GPIOD_SET_VALUE) || !bulk_one_request(bulk))
		return -1;
	if (bulk->lines[0]->request_type != GPIOD_LINE_REQUEST_DIRECTION_OUTPUT) {
		errno = EPERM;
		return -1;
	}
	for (unsigned i = 0; i < bulk->num_lines; i++)
		model_set_level(line_model(bulk->lines[i]),
				(values[i] ? 1 : 0) ^ line_active_low(bulk->lines[i]));
	return 0;
}

static int line_logical(struct gpiod_line *line)
{
	return line_model(line)->level ^ line_active_low(line);
}

int gpiod_line_get_value_bulk(struct gpiod_line_bulk *bulk, int *values)
{
	apply_due();
	if (fake_failing(FAKE_GPIOD_GET_VALUE) || !bulk_one_request(bulk))
		return -1;
	for (unsigned i = 0; i < bulk->num_lines; i++)
		values[i] = line_logical(bulk->lines[i]);
	return 0;
}

int gpiod_line_get_value(struct gpiod_line *line)
{
	apply_due();
	if (fake_failing(FAKE_GPIOD_GET_VALUE))
		return -1;
	if (!line->requested) {
		errno = EPERM;
		return -1;
	}
	return line_logical(line);
}

/* ---- libgpiod: events -------------------------------------------------------------------- */

int gpiod_line_event_wait(struct gpiod_line *line, const struct timespec *timeout)
{
	int64_t end = fake_now_ns() + (int64_t)timeout->tv_sec * 1000000000 + timeout->tv_nsec;

	if (fake_failing(FAKE_GPIOD_EVENT_WAIT))
		return -1;
	if (!line->requested || !line_is_events(line)) {
		errno = EPERM;
		return -1;
	}
	for (;;) {
		int64_t wake = end;

		apply_due();
		if (line->ev_count)
			return 1;
		for (int i = 0; i < FAKE_SCHEDULED; i++)
			if (fake.scheduled[i].used && fake.scheduled[i].due_ns < wake)
				wake = fake.scheduled[i].due_ns;
		if (fake_now_ns() >= end)
			return 0;
		fake_sleep_until(wake);
	}
}

int gpiod_line_event_read(struct gpiod_line *line, struct gpiod_line_event *event)
{
	if (!line->requested || !line_is_events(line)) {
		errno = EPERM;
		return -1;
	}
	if (!line->ev_count)
		fake_die("gpiod_line_event_read with no event queued (libgpiod would block)");
	*event = line->events[line->ev_head];
	line->ev_head = (line->ev_head + 1) % FAKE_EVENT_QUEUE;
	line->ev_count--;
	return 0;
}
