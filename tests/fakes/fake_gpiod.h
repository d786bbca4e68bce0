/*
 * A link-time fake of the libgpiod v1.6 calls the gpiod backends make (hal/gpiod_util.c,
 * hal/lights_gpiod.c, hal/feeder_gpiod.c). Tests link tests/fakes/fake_gpiod.c instead of
 * -lgpiod and drive this in-memory model:
 *
 *  - chips with a name ("gpiochip0", path "/dev/gpiochip0"), a label and a line count, found
 *    by gpiod_chip_open_lookup the way libgpiod 1.6.3 looks (number, else label, then /dev/
 *    path or name);
 *  - lines that another program holds (busy, with its consumer name);
 *  - the PHYSICAL level of every line: what an output drives (the logical value inverted on
 *    an active-low line) or what the test puts on an input. Every line starts low. Each change
 *    of level is counted, and completed high pulses are timed;
 *  - edge events on lines requested for them, queued when the test changes an input's level
 *    (now or after a delay, to arrive while the program waits); event types are logical, as
 *    the kernel reports them;
 *  - counters of chip opens and closes, requests and releases, and what is still held.
 *
 * Single-threaded, like the tests. Misuse that the real library would turn into silent wrong
 * behaviour (setting lines of two requests in one bulk, closing a NULL chip) fails loudly.
 */
#ifndef PEARLRIG_FAKE_GPIOD_H
#define PEARLRIG_FAKE_GPIOD_H

#include <stdbool.h>
#include <stdint.h>

#define FAKE_GPIOD_MAX_CHIPS 4
#define FAKE_GPIOD_MAX_LINES 64

enum fake_gpiod_call {
	FAKE_GPIOD_CHIP_OPEN,  /* gpiod_chip_open_lookup */
	FAKE_GPIOD_REQUEST,    /* gpiod_line_request_bulk and the single-line request */
	FAKE_GPIOD_SET_VALUE,  /* gpiod_line_set_value_bulk */
	FAKE_GPIOD_GET_VALUE,  /* gpiod_line_get_value[_bulk] */
	FAKE_GPIOD_EVENT_WAIT, /* gpiod_line_event_wait */
	FAKE_GPIOD_CALL_KINDS,
};

struct fake_gpiod_line_info {
	int level;             /* physical: 0 low, 1 high */
	unsigned changes;      /* times the level changed (a request can change it too) */
	unsigned pulses;       /* completed high pulses (low -> high -> low) */
	int64_t last_pulse_ns; /* length of the last completed high pulse */
	bool requested;        /* held by the program under test */
	bool output, events, active_low; /* how it was (last) requested */
	char consumer[32];     /* the program's consumer name while requested */
};

struct fake_gpiod_stats {
	unsigned chip_opens, chip_closes;
	unsigned chips_held;       /* chip handles open now */
	unsigned requests;         /* successful requests (a bulk counts once) */
	unsigned lines_requested;  /* lines in those requests */
	unsigned lines_released;   /* released by gpiod_line_release[_bulk] */
	unsigned released_by_close; /* still requested when gpiod_chip_close freed them */
	unsigned lines_held;       /* requested now */
};

/* Forget every chip and counter and free what the program left open. */
void fake_gpiod_reset(void);

/* Add a chip; returns its index for the calls below. */
int fake_gpiod_add_chip(const char *name, const char *label, unsigned num_lines);

/* Opening the chip fails with errno err (0 = opens again). */
void fake_gpiod_chip_open_error(int chip, int err);

/* Another program holds the line under this consumer name (NULL = not held). */
void fake_gpiod_set_busy(int chip, unsigned offset, const char *consumer);

/* Put a physical level on an input line now, or delay_ms from now (applied when the program
 * next reads or waits). */
void fake_gpiod_set_input(int chip, unsigned offset, int level);
void fake_gpiod_schedule_input(int chip, unsigned offset, int level, int delay_ms);

/* The next call of this kind fails with errno err, once. */
void fake_gpiod_fail_next(enum fake_gpiod_call call, int err);

struct fake_gpiod_line_info fake_gpiod_line(int chip, unsigned offset);
struct fake_gpiod_stats fake_gpiod_stats(void);

#endif
