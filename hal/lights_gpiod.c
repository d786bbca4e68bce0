/*
 * Lights on plain GPIO lines through libgpiod (the v1.6 API Debian 12 ships).
 *
 * One output line per channel, on for power > 0: a GPIO line is on or off, so there is no PWM
 * here (power 0.3 and 1.0 both mean fully on). The lines are requested at open and held until
 * close, because the kernel frees a released line (and the process's exit releases them all),
 * after which its level is whatever the driver leaves.
 */
#include "hal.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "backends.h"
#include "gpiod_util.h"

struct lights_gpiod {
	struct gpiod_chip *chip;
	struct gpiod_util_outputs out;
};

static int lights_gpiod_open(struct lights *l, const struct lights_config *cfg,
			     struct sim_world *world)
{
	struct lights_gpiod *lg;
	char consumer[sizeof(cfg->consumer) + 1];
	int first, dup, ret;

	(void)world;
	l->priv = NULL;
	l->channel_count = 0;
	if (cfg->channel_count < 1 || cfg->channel_count > HAL_MAX_CHANNELS) {
		snprintf(l->error, sizeof(l->error), "lights: %d channels configured (1..%d)",
			 cfg->channel_count, HAL_MAX_CHANNELS);
		return -EINVAL;
	}
	dup = gpiod_util_find_duplicate(cfg->offsets, cfg->channel_count, &first);
	if (dup >= 0) {
		snprintf(l->error, sizeof(l->error),
			 "lights: channels %d and %d both use line %u of gpio chip '%s'", first, dup,
			 cfg->offsets[dup], cfg->chip);
		return -EINVAL;
	}
	snprintf(consumer, sizeof(consumer), "%.*s", (int)sizeof(cfg->consumer), cfg->consumer);
	if (!consumer[0])
		snprintf(consumer, sizeof(consumer), "%s", GPIOD_UTIL_DEFAULT_CONSUMER);

	lg = calloc(1, sizeof(*lg));
	if (!lg) {
		snprintf(l->error, sizeof(l->error), "lights: out of memory");
		return -ENOMEM;
	}
	ret = gpiod_util_chip_open(cfg->chip, &lg->chip, l->error, sizeof(l->error));
	if (ret)
		goto out_free;
	/* libgpiod copies the consumer name into the request */
	ret = gpiod_util_outputs_request(&lg->out, lg->chip, cfg->offsets, cfg->active_low,
					 cfg->channel_count, consumer, "lights channel", l->error,
					 sizeof(l->error));
	if (ret)
		goto out_close_chip;

	l->priv = lg;
	l->channel_count = cfg->channel_count;
	return 0;

out_close_chip:
	gpiod_chip_close(lg->chip);
out_free:
	free(lg);
	return ret;
}

static int lights_gpiod_set(struct lights *l, const double *power)
{
	struct lights_gpiod *lg = l->priv;
	int values[HAL_MAX_CHANNELS];
	int ret;

	if (!lg) {
		snprintf(l->error, sizeof(l->error), "lights: not open");
		return -ENODEV;
	}
	for (int c = 0; c < l->channel_count; c++)
		values[c] = power[c] > 0; /* on/off only: no PWM on a plain GPIO line */
	ret = gpiod_util_outputs_set(&lg->out, values, l->error, sizeof(l->error));
	if (ret) {
		/* leave the bank dark rather than half-set; the first error is the one reported */
		char ignored[HAL_ERROR_LEN];
		int off[HAL_MAX_CHANNELS] = { 0 };

		gpiod_util_outputs_set(&lg->out, off, ignored, sizeof(ignored));
	}
	return ret;
}

static int lights_gpiod_get(struct lights *l, double *power)
{
	struct lights_gpiod *lg = l->priv;
	int values[HAL_MAX_CHANNELS];
	int ret;

	if (!lg) {
		snprintf(l->error, sizeof(l->error), "lights: not open");
		return -ENODEV;
	}
	ret = gpiod_util_outputs_get(&lg->out, values, l->error, sizeof(l->error));
	if (ret)
		return ret;
	for (int c = 0; c < l->channel_count; c++)
		power[c] = values[c] ? 1.0 : 0.0;
	return 0;
}

/* open cleans up after itself, so a failed open leaves priv NULL and this does nothing */
static void lights_gpiod_close(struct lights *l)
{
	struct lights_gpiod *lg = l->priv;

	if (!lg)
		return;
	gpiod_util_outputs_release(&lg->out);
	gpiod_chip_close(lg->chip);
	free(lg);
	l->priv = NULL;
}

const struct lights_ops lights_gpiod_ops = {
	.name = "gpiod",
	.open = lights_gpiod_open,
	.set = lights_gpiod_set,
	.get = lights_gpiod_get,
	.close = lights_gpiod_close,
};
