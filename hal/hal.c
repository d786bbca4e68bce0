/* The backend table: which driver name means which ops (the one place that knows). */
#include "hal.h"

#include <errno.h>
#include <stdio.h>
#include <string.h>

#include "backends.h"

static const struct lights_ops *const lights_backends[] = { &lights_gpiod_ops, &lights_sim_ops };
static const struct camera_ops *const camera_backends[] = {
	&camera_v4l2_ops, &camera_libcamera_ops, &camera_sim_ops,
};
static const struct feeder_ops *const feeder_backends[] = { &feeder_gpiod_ops, &feeder_sim_ops };

#define FIND(table, driver)                                                     \
	do {                                                                    \
		for (size_t i_ = 0; i_ < sizeof(table) / sizeof(table[0]); i_++) \
			if (!strcmp(table[i_]->name, driver))                   \
				return table[i_];                               \
		return NULL;                                                    \
	} while (0)

const struct lights_ops *hal_lights_backend(const char *driver)
{
	FIND(lights_backends, driver);
}

const struct camera_ops *hal_camera_backend(const char *driver)
{
	FIND(camera_backends, driver);
}

const struct feeder_ops *hal_feeder_backend(const char *driver)
{
	FIND(feeder_backends, driver);
}

int hal_lights_open(struct lights *l, const struct lights_config *cfg, struct sim_world *world)
{
	int ret;

	memset(l, 0, sizeof(*l));
	l->ops = hal_lights_backend(cfg->driver);
	if (!l->ops) {
		snprintf(l->error, sizeof(l->error), "unknown lights driver '%s' (gpiod, sim)",
			 cfg->driver);
		return -ENOENT;
	}
	ret = l->ops->open(l, cfg, world);
	if (ret)
		l->ops->close(l);
	return ret;
}

int hal_camera_open(struct camera *c, const struct camera_config *cfg, struct sim_world *world)
{
	int ret;

	memset(c, 0, sizeof(*c));
	c->ops = hal_camera_backend(cfg->driver);
	if (!c->ops) {
		snprintf(c->error, sizeof(c->error),
			 "unknown camera driver '%s' (v4l2, libcamera, sim)", cfg->driver);
		return -ENOENT;
	}
	ret = c->ops->open(c, cfg, world);
	if (ret)
		c->ops->close(c);
	return ret;
}

int hal_feeder_open(struct feeder *f, const struct feeder_config *cfg, struct sim_world *world)
{
	int ret;

	memset(f, 0, sizeof(*f));
	f->ops = hal_feeder_backend(cfg->driver);
	if (!f->ops) {
		snprintf(f->error, sizeof(f->error), "unknown feeder driver '%s' (gpiod, sim)",
			 cfg->driver);
		return -ENOENT;
	}
	ret = f->ops->open(f, cfg, world);
	if (ret)
		f->ops->close(f);
	return ret;
}
