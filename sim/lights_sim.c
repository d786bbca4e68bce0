/* The simulated light bank: keeps each channel's drive, pushes it into the sim world (when
 * there is one) and, with cfg->log_path, appends one line per change of the on/off state:
 * "<CLOCK_MONOTONIC ms> <0|1 per channel, channel 0 first, space separated>", flushed at
 * once; close always appends the all-off line. A set() with a bad power switches every
 * channel off (and logs it) before it fails. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "backends.h"
#include "sim_world.h"

struct lights_sim {
	struct sim_world *world;
	int count;
	double power[HAL_MAX_CHANNELS];
	FILE *log;
};

static long long monotonic_ms(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (long long)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

static void log_state(struct lights_sim *s)
{
	if (!s->log)
		return;
	fprintf(s->log, "%lld", monotonic_ms());
	for (int c = 0; c < s->count; c++)
		fprintf(s->log, " %d", s->power[c] > 0);
	fputc('\n', s->log);
	fflush(s->log);
}

static void switch_off(struct lights_sim *s)
{
	memset(s->power, 0, sizeof(s->power));
	if (s->world)
		sim_world_set_lights(s->world, s->count, s->power);
	log_state(s);
}

static int lights_sim_open(struct lights *l, const struct lights_config *cfg,
			   struct sim_world *world)
{
	struct lights_sim *s;

	if (cfg->fault_busy) {
		snprintf(l->error, sizeof(l->error), "line busy (simulated)");
		return -EBUSY;
	}
	if (cfg->channel_count < 1 || cfg->channel_count > HAL_MAX_CHANNELS) {
		snprintf(l->error, sizeof(l->error), "sim lights: channel_count %d not in 1..%d",
			 cfg->channel_count, HAL_MAX_CHANNELS);
		return -EINVAL;
	}
	if (world && cfg->channel_count != sim_world_geometry(world)->led_count) {
		snprintf(l->error, sizeof(l->error),
			 "sim lights: channel_count %d but the sim geometry has %d LEDs",
			 cfg->channel_count, sim_world_geometry(world)->led_count);
		return -EINVAL;
	}
	s = calloc(1, sizeof(*s));
	if (!s) {
		snprintf(l->error, sizeof(l->error), "sim lights: out of memory");
		return -ENOMEM;
	}
	s->world = world;
	s->count = cfg->channel_count;
	if (cfg->log_path[0]) {
		s->log = fopen(cfg->log_path, "a");
		if (!s->log) {
			int ret = -errno;

			snprintf(l->error, sizeof(l->error), "sim lights: cannot open log %s: %s",
				 cfg->log_path, strerror(errno));
			free(s);
			return ret;
		}
	}
	l->priv = s;
	l->channel_count = s->count;
	if (world)
		sim_world_set_lights(world, s->count, s->power);
	return 0;
}

static int lights_sim_set(struct lights *l, const double *power)
{
	struct lights_sim *s = l->priv;
	int changed = 0;

	if (!s)
		return -EBADF;
	for (int c = 0; c < s->count; c++)
		if (!(power[c] >= 0 && power[c] <= 1)) {
			snprintf(l->error, sizeof(l->error),
				 "sim lights: channel %d power %g not in [0, 1]; all off", c,
				 power[c]);
			switch_off(s); /* every error path leaves the bank dark */
			return -EINVAL;
		}
	for (int c = 0; c < s->count; c++) {
		changed |= (power[c] > 0) != (s->power[c] > 0);
		s->power[c] = power[c];
	}
	if (s->world)
		sim_world_set_lights(s->world, s->count, s->power);
	if (changed)
		log_state(s);
	return 0;
}

static int lights_sim_get(struct lights *l, double *power)
{
	struct lights_sim *s = l->priv;

	if (!s)
		return -EBADF;
	memcpy(power, s->power, (size_t)s->count * sizeof(*power));
	return 0;
}

static void lights_sim_close(struct lights *l)
{
	struct lights_sim *s = l->priv;

	if (!s)
		return;
	switch_off(s);
	if (s->log)
		fclose(s->log);
	free(s);
	l->priv = NULL;
}

const struct lights_ops lights_sim_ops = {
	.name = "sim",
	.open = lights_sim_open,
	.set = lights_sim_set,
	.get = lights_sim_get,
	.close = lights_sim_close,
};
