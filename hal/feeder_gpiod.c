/*
 * A feeder on GPIO lines through libgpiod (the v1.6 API Debian 12 ships): a "pearl present"
 * input (active-low configurable) and one output per eject bin, pulsed to eject.
 *
 * A pearl is counted when present becomes active after having been inactive, so a pearl that
 * is still in place after its eject is not counted twice, and one already in place at open is
 * counted once. The input is requested for edge events on both edges: the events wake next()
 * without polling and catch a pearl that passes faster than the level can be read; the level
 * is read after every wake so a missed or misreported edge cannot lose a pearl for good.
 */
#include "hal.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "backends.h"
#include "gpiod_util.h"

/* how long an eject line is driven high: long enough for a solenoid or air valve to act */
#define FEEDER_GPIOD_EJECT_PULSE_MS 50

struct feeder_gpiod {
	struct gpiod_chip *chip;
	struct gpiod_line *present;
	bool armed;		/* present was seen inactive since the last pearl */
	uint64_t last_id;
	struct gpiod_util_outputs bins;
};

static int64_t now_ms(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

static void sleep_ms(int ms)
{
	struct timespec ts = { .tv_sec = ms / 1000, .tv_nsec = (long)(ms % 1000) * 1000000 };

	while (nanosleep(&ts, &ts) && errno == EINTR)
		;
}

static int feeder_gpiod_check(struct feeder *f, const struct feeder_config *cfg)
{
	unsigned offsets[1 + HAL_MAX_BINS];
	int first, dup;

	if (cfg->bin_count < 0 || cfg->bin_count > HAL_MAX_BINS) {
		snprintf(f->error, sizeof(f->error), "feeder: %d eject bins configured (0..%d)",
			 cfg->bin_count, HAL_MAX_BINS);
		return -EINVAL;
	}
	offsets[0] = cfg->present_offset;
	memcpy(offsets + 1, cfg->bin_offsets, (size_t)cfg->bin_count * sizeof(offsets[0]));
	dup = gpiod_util_find_duplicate(offsets, 1 + cfg->bin_count, &first);
	if (dup < 0)
		return 0;
	if (first == 0)
		snprintf(f->error, sizeof(f->error),
			 "feeder: bin %d uses line %u of gpio chip '%s', the present input's line",
			 dup - 1, offsets[dup], cfg->chip);
	else
		snprintf(f->error, sizeof(f->error),
			 "feeder: bins %d and %d both use line %u of gpio chip '%s'", first - 1,
			 dup - 1, offsets[dup], cfg->chip);
	return -EINVAL;
}

static int feeder_gpiod_open(struct feeder *f, const struct feeder_config *cfg,
			     struct sim_world *world)
{
	static const char present_role[] = "feeder present input";
	struct feeder_gpiod *fg;
	char consumer[sizeof(cfg->consumer) + 1];
	int ret;

	(void)world;
	f->priv = NULL;
	f->bin_count = 0;
	ret = feeder_gpiod_check(f, cfg);
	if (ret)
		return ret;
	snprintf(consumer, sizeof(consumer), "%.*s", (int)sizeof(cfg->consumer), cfg->consumer);
	if (!consumer[0])
		snprintf(consumer, sizeof(consumer), "%s", GPIOD_UTIL_DEFAULT_CONSUMER);

	fg = calloc(1, sizeof(*fg));
	if (!fg) {
		snprintf(f->error, sizeof(f->error), "feeder: out of memory");
		return -ENOMEM;
	}
	fg->armed = true;
	ret = gpiod_util_chip_open(cfg->chip, &fg->chip, f->error, sizeof(f->error));
	if (ret)
		goto out_free;
	ret = gpiod_util_line_get(fg->chip, cfg->present_offset, present_role, &fg->present,
				  f->error, sizeof(f->error));
	if (ret)
		goto out_close_chip;
	errno = 0;
	if (gpiod_line_request_both_edges_events_flags(
		    fg->present, consumer,
		    cfg->present_active_low ? GPIOD_LINE_REQUEST_FLAG_ACTIVE_LOW : 0)) {
		ret = gpiod_util_request_error(fg->present, cfg->present_offset,
					       gpiod_chip_name(fg->chip), present_role, errno,
					       f->error, sizeof(f->error));
		goto out_close_chip;
	}
	ret = gpiod_util_outputs_request(&fg->bins, fg->chip, cfg->bin_offsets, NULL,
					 cfg->bin_count, consumer, "feeder bin", f->error,
					 sizeof(f->error));
	if (ret)
		goto out_release_present;

	f->priv = fg;
	f->bin_count = cfg->bin_count;
	return 0;

out_release_present:
	gpiod_line_release(fg->present);
out_close_chip:
	gpiod_chip_close(fg->chip);
out_free:
	free(fg);
	return ret;
}

/* Read queued edges without blocking; true as soon as one is a pearl arriving (the rest stay
 * queued for the next call). */
static int feeder_gpiod_drain(struct feeder *f, struct feeder_gpiod *fg, bool *arrived)
{
	static const struct timespec no_wait = { 0, 0 };
	struct gpiod_line_event ev;
	int ret;

	*arrived = false;
	for (;;) {
		errno = 0;
		ret = gpiod_line_event_wait(fg->present, &no_wait);
		if (ret == 0)
			return 0;
		if (ret < 0 || gpiod_line_event_read(fg->present, &ev)) {
			if (errno == EINTR)
				continue;
			snprintf(f->error, sizeof(f->error),
				 "feeder: cannot read events of the present input on %s: %s",
				 gpiod_chip_name(fg->chip), strerror(errno ? errno : EIO));
			return -EIO;
		}
		/* event types are logical: the kernel applies the active-low flag */
		if (ev.event_type == GPIOD_LINE_EVENT_FALLING_EDGE) {
			fg->armed = true;
		} else if (fg->armed) {
			fg->armed = false;
			*arrived = true;
			return 0;
		}
	}
}

/* timeout_ms < 0 waits without limit, as poll(2) does */
static int feeder_gpiod_next(struct feeder *f, uint64_t *pearl_id, int timeout_ms)
{
	struct feeder_gpiod *fg = f->priv;
	int64_t deadline = now_ms() + (timeout_ms > 0 ? timeout_ms : 0);
	int64_t left_ms;
	struct timespec wait;
	bool arrived;
	int ret, value;

	if (!fg) {
		snprintf(f->error, sizeof(f->error), "feeder: not open");
		return -ENODEV;
	}
	for (;;) {
		ret = feeder_gpiod_drain(f, fg, &arrived);
		if (ret)
			return ret;
		if (!arrived) {
			errno = 0;
			value = gpiod_line_get_value(fg->present);
			if (value < 0) {
				snprintf(f->error, sizeof(f->error),
					 "feeder: cannot read the present input on %s: %s",
					 gpiod_chip_name(fg->chip), strerror(errno ? errno : EIO));
				return -EIO;
			}
			if (!value) {
				fg->armed = true;
			} else if (fg->armed) {
				fg->armed = false;
				arrived = true;
			}
		}
		if (arrived) {
			*pearl_id = ++fg->last_id;
			return 0;
		}

		left_ms = deadline - now_ms();
		if (timeout_ms >= 0 && left_ms <= 0)
			return -ETIMEDOUT;
		if (timeout_ms < 0)
			left_ms = 1000; /* wake now and then; an edge wakes at once */
		wait.tv_sec = (time_t)(left_ms / 1000);
		wait.tv_nsec = (long)(left_ms % 1000) * 1000000;
		errno = 0;
		ret = gpiod_line_event_wait(fg->present, &wait);
		if (ret < 0 && errno != EINTR) {
			snprintf(f->error, sizeof(f->error),
				 "feeder: cannot wait for the present input on %s: %s",
				 gpiod_chip_name(fg->chip), strerror(errno ? errno : EIO));
			return -EIO;
		}
	}
}

/* Blocks for the pulse (FEEDER_GPIOD_EJECT_PULSE_MS). */
static int feeder_gpiod_eject(struct feeder *f, int bin)
{
	struct feeder_gpiod *fg = f->priv;
	char ignored[HAL_ERROR_LEN];
	int ret, end;

	if (!fg) {
		snprintf(f->error, sizeof(f->error), "feeder: not open");
		return -ENODEV;
	}
	if (bin < 0 || bin >= f->bin_count) {
		snprintf(f->error, sizeof(f->error), "feeder: no eject bin %d (%d bins configured)",
			 bin, f->bin_count);
		return -EINVAL;
	}
	ret = gpiod_util_outputs_set_one(&fg->bins, bin, 1, f->error, sizeof(f->error));
	if (!ret)
		sleep_ms(FEEDER_GPIOD_EJECT_PULSE_MS);
	/* always try to end the pulse, even after a failed start (whose error is kept) */
	end = gpiod_util_outputs_set_one(&fg->bins, bin, 0, ret ? ignored : f->error,
					 sizeof(ignored));
	return ret ? ret : end;
}

static void feeder_gpiod_close(struct feeder *f)
{
	struct feeder_gpiod *fg = f->priv;

	if (!fg)
		return;
	gpiod_util_outputs_release(&fg->bins);
	gpiod_line_release(fg->present);
	gpiod_chip_close(fg->chip);
	free(fg);
	f->priv = NULL;
}

const struct feeder_ops feeder_gpiod_ops = {
	.name = "gpiod",
	.open = feeder_gpiod_open,
	.next = feeder_gpiod_next,
	.eject = feeder_gpiod_eject,
	.close = feeder_gpiod_close,
};
