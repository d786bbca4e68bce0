/* Helpers shared by the libgpiod backends (hal/lights_gpiod.c, hal/feeder_gpiod.c). */
#include "gpiod_util.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>

int gpiod_util_chip_open(const char *descr, struct gpiod_chip **chip, char *msg, size_t len)
{
	int err;

	*chip = NULL;
	if (!descr || !descr[0]) {
		snprintf(msg, len, "no gpio chip configured (give its name, /dev path, number or label)");
		return -EINVAL;
	}
	/*
	 * libgpiod 1.6's lookup tries a number ("0" = /dev/gpiochip0) or else the label first,
	 * then a /dev/ path or a name, so it already covers every form the config allows.
	 */
	errno = 0;
	*chip = gpiod_chip_open_lookup(descr);
	if (*chip)
		return 0;
	err = errno ? errno : ENOENT;
	switch (err) {
	case ENOENT:
		snprintf(msg, len,
			 "gpio chip '%s' not found (tried it as a number, label, /dev path and name; "
			 "gpiodetect lists the chips)", descr);
		return -ENOENT;
	case EACCES:
	case EPERM:
		snprintf(msg, len, "cannot open gpio chip '%s': %s (is the user in the gpio group?)",
			 descr, strerror(err));
		return -err;
	case ENOTTY:
	case ENODEV:
		snprintf(msg, len, "'%s' is not a gpio chip (%s)", descr, strerror(err));
		return -ENODEV;
	default:
		snprintf(msg, len, "cannot open gpio chip '%s': %s", descr, strerror(err));
		return -err;
	}
}

int gpiod_util_line_get(struct gpiod_chip *chip, unsigned offset, const char *what,
			struct gpiod_line **line, char *msg, size_t len)
{
	unsigned num_lines = gpiod_chip_num_lines(chip);
	int err;

	*line = NULL;
	if (offset >= num_lines) {
		snprintf(msg, len, "line %u of %s (%s) is out of range: the chip has %u lines",
			 offset, gpiod_chip_name(chip), what, num_lines);
		return -EINVAL;
	}
	errno = 0;
	*line = gpiod_chip_get_line(chip, offset);
	if (!*line) {
		err = errno ? errno : EIO;
		snprintf(msg, len, "cannot get line %u of %s (%s): %s", offset, gpiod_chip_name(chip),
			 what, strerror(err));
		return -err;
	}
	return 0;
}

/* Whether the kernel says line is held, and by whom (NULL when it does not say). */
static bool line_holder(struct gpiod_line *line, const char **consumer)
{
	*consumer = NULL;
	if (gpiod_line_update(line))
		return false;
	if (!gpiod_line_is_used(line))
		return false;
	*consumer = gpiod_line_consumer(line);
	if (*consumer && !(*consumer)[0])
		*consumer = NULL;
	return true;
}

int gpiod_util_request_error(struct gpiod_line *line, unsigned offset, const char *chip_name,
			     const char *what, int err, char *msg, size_t len)
{
	const char *consumer = NULL;

	if (!err)
		err = EIO;
	if (err != EBUSY) {
		snprintf(msg, len, "cannot request line %u of %s (%s): %s", offset, chip_name, what,
			 strerror(err));
		return -err;
	}
	if (line)
		line_holder(line, &consumer);
	if (consumer)
		snprintf(msg, len, "line %u of %s (%s) is busy (used by '%s')", offset, chip_name,
			 what, consumer);
	else
		snprintf(msg, len,
			 "line %u of %s (%s) is busy (held by the kernel or another program; "
			 "gpioinfo shows which)", offset, chip_name, what);
	return -EBUSY;
}

int gpiod_util_find_duplicate(const unsigned *offsets, int count, int *first)
{
	for (int i = 1; i < count; i++) {
		for (int j = 0; j < i; j++) {
			if (offsets[i] == offsets[j]) {
				*first = j;
				return i;
			}
		}
	}
	return -1;
}

/* "3, 4 and 9" into buf: the offsets of a group, for messages. */
static const char *group_offsets(const struct gpiod_util_outputs *out,
				 struct gpiod_util_output_group *grp, char *buf, size_t len)
{
	unsigned n = gpiod_line_bulk_num_lines(&grp->bulk);
	size_t used = 0;

	buf[0] = '\0';
	for (unsigned i = 0; i < n && used < len; i++) {
		const char *sep = i == 0 ? "" : i + 1 == n ? " and " : ", ";
		int w = snprintf(buf + used, len - used, "%s%u", sep, out->offsets[grp->channel[i]]);

		if (w < 0)
			break;
		used += (size_t)w;
	}
	return buf;
}

static int group_write(struct gpiod_util_outputs *out, struct gpiod_util_output_group *grp,
		       char *msg, size_t len)
{
	int vals[GPIOD_UTIL_MAX_LINES];
	unsigned n = gpiod_line_bulk_num_lines(&grp->bulk);
	char offsets[128];
	int err;

	if (!n)
		return 0;
	if (!grp->requested) {
		snprintf(msg, len, "lines %s of %s are not requested",
			 group_offsets(out, grp, offsets, sizeof(offsets)), out->chip_name);
		return -ENODEV;
	}
	for (unsigned i = 0; i < n; i++)
		vals[i] = out->values[grp->channel[i]];
	errno = 0;
	if (gpiod_line_set_value_bulk(&grp->bulk, vals)) {
		err = errno ? errno : EIO;
		snprintf(msg, len, "cannot set line(s) %s of %s: %s",
			 group_offsets(out, grp, offsets, sizeof(offsets)), out->chip_name,
			 strerror(err));
		return -err;
	}
	return 0;
}

/* The message for a failed bulk request: the first line the kernel reports as held. */
static int group_request_error(struct gpiod_util_outputs *out,
			       struct gpiod_util_output_group *grp, int err, const char *what,
			       char *msg, size_t len)
{
	unsigned n = gpiod_line_bulk_num_lines(&grp->bulk);
	unsigned pick = 0;
	const char *consumer;
	char role[64];

	if (err == EBUSY) {
		for (unsigned i = 0; i < n; i++) {
			if (line_holder(gpiod_line_bulk_get_line(&grp->bulk, i), &consumer)) {
				pick = i;
				break;
			}
		}
	}
	snprintf(role, sizeof(role), "%s %d", what, grp->channel[pick]);
	return gpiod_util_request_error(gpiod_line_bulk_get_line(&grp->bulk, pick),
					out->offsets[grp->channel[pick]], out->chip_name, role, err,
					msg, len);
}

int gpiod_util_outputs_request(struct gpiod_util_outputs *out, struct gpiod_chip *chip,
			       const unsigned *offsets, const bool *active_low, int count,
			       const char *consumer, const char *what, char *msg, size_t len)
{
	struct gpiod_line_request_config config = {
		.consumer = consumer,
		.request_type = GPIOD_LINE_REQUEST_DIRECTION_OUTPUT,
	};
	static const int off[GPIOD_UTIL_MAX_LINES]; /* logical 0: every line starts off */
	struct gpiod_util_output_group *grp;
	struct gpiod_line *line;
	char role[64];
	int ret;

	memset(out, 0, sizeof(*out));
	out->chip_name = gpiod_chip_name(chip);
	if (count < 0 || count > GPIOD_UTIL_MAX_LINES) {
		snprintf(msg, len, "%d %s lines on %s: at most %d", count, what, out->chip_name,
			 GPIOD_UTIL_MAX_LINES);
		return -EINVAL;
	}
	for (int c = 0; c < count; c++) {
		snprintf(role, sizeof(role), "%s %d", what, c);
		ret = gpiod_util_line_get(chip, offsets[c], role, &line, msg, len);
		if (ret)
			return ret; /* nothing requested yet */
		out->offsets[c] = offsets[c];
		grp = &out->group[active_low && active_low[c] ? 1 : 0];
		grp->channel[gpiod_line_bulk_num_lines(&grp->bulk)] = c;
		gpiod_line_bulk_add(&grp->bulk, line);
	}
	out->count = count;

	for (int g = 0; g < 2; g++) {
		grp = &out->group[g];
		if (!gpiod_line_bulk_num_lines(&grp->bulk))
			continue;
		config.flags = g ? GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW : 0;
		errno = 0;
		if (gpiod_line_request_bulk(&grp->bulk, &config, off)) {
			ret = group_request_error(out, grp, errno, what, msg, len);
			goto out_release;
		}
		grp->requested = true;
	}
	return 0;

out_release:
	gpiod_util_outputs_release(out);
	return ret;
}

int gpiod_util_outputs_set(struct gpiod_util_outputs *out, const int *values, char *msg,
			   size_t len)
{
	int ret;

	for (int c = 0; c < out->count; c++)
		out->values[c] = values[c] ? 1 : 0;
	for (int g = 0; g < 2; g++) {
		ret = group_write(out, &out->group[g], msg, len);
		if (ret)
			return ret;
	}
	return 0;
}

int gpiod_util_outputs_set_one(struct gpiod_util_outputs *out, int channel, int value,
			       char *msg, size_t len)
{
	int ret;

	if (channel < 0 || channel >= out->count) {
		snprintf(msg, len, "channel %d out of range (0..%d)", channel, out->count - 1);
		return -EINVAL;
	}
	out->values[channel] = value ? 1 : 0;
	/* the other lines are written with the values they already have */
	for (int g = 0; g < 2; g++) {
		ret = group_write(out, &out->group[g], msg, len);
		if (ret)
			return ret;
	}
	return 0;
}

int gpiod_util_outputs_get(struct gpiod_util_outputs *out, int *values, char *msg, size_t len)
{
	int vals[GPIOD_UTIL_MAX_LINES];
	char offsets[128];
	int err;

	for (int g = 0; g < 2; g++) {
		struct gpiod_util_output_group *grp = &out->group[g];
		unsigned n = gpiod_line_bulk_num_lines(&grp->bulk);

		if (!n)
			continue;
		if (!grp->requested) {
			snprintf(msg, len, "lines %s of %s are not requested",
				 group_offsets(out, grp, offsets, sizeof(offsets)), out->chip_name);
			return -ENODEV;
		}
		errno = 0;
		if (gpiod_line_get_value_bulk(&grp->bulk, vals)) {
			err = errno ? errno : EIO;
			snprintf(msg, len, "cannot read line(s) %s of %s: %s",
				 group_offsets(out, grp, offsets, sizeof(offsets)), out->chip_name,
				 strerror(err));
			return -err;
		}
		for (unsigned i = 0; i < n; i++)
			values[grp->channel[i]] = vals[i] ? 1 : 0;
	}
	return 0;
}

void gpiod_util_outputs_release(struct gpiod_util_outputs *out)
{
	char ignored[128];

	for (int c = 0; c < out->count; c++)
		out->values[c] = 0;
	for (int g = 0; g < 2; g++) {
		struct gpiod_util_output_group *grp = &out->group[g];

		if (!grp->requested)
			continue;
		/* off before release: a released line keeps or loses its level as the driver likes */
		group_write(out, grp, ignored, sizeof(ignored));
		gpiod_line_release_bulk(&grp->bulk);
		grp->requested = false;
	}
}
