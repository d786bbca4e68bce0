/* Helpers shared by the libgpiod (v1.6 API) lights and feeder backends: opening a chip by
 * name, path, number or label, and holding a set of output lines whose active-low flags may
 * differ. Every function that fails returns a negative errno and writes a message naming the
 * chip, the line offset and the line's role ("lights channel 3") into msg. */
#ifndef PEARLRIG_GPIOD_UTIL_H
#define PEARLRIG_GPIOD_UTIL_H

#include <gpiod.h>
#include <stdbool.h>
#include <stddef.h>

/* shown by gpioinfo when the rig config names no consumer */
#define GPIOD_UTIL_DEFAULT_CONSUMER "pearlrig"
#define GPIOD_UTIL_MAX_LINES GPIOD_LINE_BULK_MAX_LINES

/* Open the chip cfg names: "gpiochip0", "/dev/gpiochip0", "0" or a label such as
 * "pinctrl-bcm2711". -ENOENT when no chip matches. */
int gpiod_util_chip_open(const char *descr, struct gpiod_chip **chip, char *msg, size_t len);

/* The line at offset, -EINVAL when the chip has no such line. what names its role. */
int gpiod_util_line_get(struct gpiod_chip *chip, unsigned offset, const char *what,
			struct gpiod_line **line, char *msg, size_t len);

/* The message and errno for a request of line that failed with err (errno): -EBUSY naming
 * the consumer that holds it when the kernel says who. */
int gpiod_util_request_error(struct gpiod_line *line, unsigned offset, const char *chip_name,
			     const char *what, int err, char *msg, size_t len);

/* Index of the first entry of offsets[0..count) that repeats an earlier one (its first use in
 * *first), or -1 when all differ. */
int gpiod_util_find_duplicate(const unsigned *offsets, int count, int *first);

/*
 * Output lines held for as long as the rig runs. libgpiod v1 applies one configuration to a
 * whole bulk request, so the lines are requested in at most two bulks: the active-high lines
 * and the active-low ones. Values are logical (1 = on); the kernel inverts active-low lines.
 */
struct gpiod_util_output_group {
	struct gpiod_line_bulk bulk;
	int channel[GPIOD_UTIL_MAX_LINES]; /* channel of each line in bulk */
	bool requested;
};

struct gpiod_util_outputs {
	const char *chip_name;
	int count;
	unsigned offsets[GPIOD_UTIL_MAX_LINES];
	int values[GPIOD_UTIL_MAX_LINES]; /* logical, as last written */
	struct gpiod_util_output_group group[2]; /* [0] active-high, [1] active-low */
};

/* Request count lines at offsets (active_low may be NULL: all active-high) as outputs, off.
 * Offsets must be in range and distinct (checked by the caller). On failure nothing is left
 * requested. what names the role of each line: "<what> <channel>". */
int gpiod_util_outputs_request(struct gpiod_util_outputs *out, struct gpiod_chip *chip,
			       const unsigned *offsets, const bool *active_low, int count,
			       const char *consumer, const char *what, char *msg, size_t len);

/* Write logical values[0..count) (nonzero = on). */
int gpiod_util_outputs_set(struct gpiod_util_outputs *out, const int *values, char *msg,
			   size_t len);

/* Write one channel, leaving the others as they are. */
int gpiod_util_outputs_set_one(struct gpiod_util_outputs *out, int channel, int value,
			       char *msg, size_t len);

/* Read the logical values back from the lines. */
int gpiod_util_outputs_get(struct gpiod_util_outputs *out, int *values, char *msg, size_t len);

/* Switch every line off (best effort) and release it. Safe to call again, and on a set whose
 * request failed or never happened (zero-filled). */
void gpiod_util_outputs_release(struct gpiod_util_outputs *out);

#endif
