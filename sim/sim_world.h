/* The simulated rig's shared state: what the simulated lights, camera and feeder agree on —
 * the rig's geometry, which LEDs are on, the pearl in front of the camera, and the truth of
 * every pearl the feeder handed out. Thread-safe: the station may grab the next pearl's
 * frames while it analyses the last. */
#ifndef PEARLRIG_SIM_WORLD_H
#define PEARLRIG_SIM_WORLD_H

#include <stdint.h>

#include "hal.h"
#include "illuminant.h"
#include "nacre.h"
#include "render.h"

/* One LED of the rig, in the rig frame (mm; the pearl's seat is the origin, z up toward the
 * camera). */
struct sim_led {
	double position_mm[3];
	double radius_mm;
	double power;               /* irradiance at 1 mm at full drive (render.h, DISC light) */
	struct illuminant spectrum;
};

struct sim_geometry {
	/* the camera: a pinhole at position_mm looking at target_mm */
	double camera_position_mm[3], camera_target_mm[3], camera_up[3];
	double focal_length_mm, sensor_width_mm;
	int led_count;              /* = the light bank's channel count */
	struct sim_led leds[HAL_MAX_CHANNELS];
	double enclosure_rgb[3];    /* the enclosure's radiance seen in the mirror */
};

/* The population the feeder draws from (issue 5: grades, sizes, shapes, colours, blemishes). */
struct sim_population {
	uint64_t seed;
	int count;                        /* pearls before the feeder runs dry */
	double diameter_mm_min, diameter_mm_max;
	double aragonite_nm_min, aragonite_nm_max, aragonite_nm_step; /* a grid: few tables */
	double off_round_fraction;        /* share of oval/button/drop/baroque pearls */
	double blemish_density_max_per_mm2;
	double position_jitter_mm;        /* how far from the seat a pearl may sit */
};

/* Everything that made one simulated pearl: its render parameters and nacre. */
struct sim_pearl_truth {
	uint64_t id;
	struct render_pearl pearl;  /* tables pointer is not part of the truth: NULL */
	struct nacre nacre;
	double luster;              /* the control values it was drawn with, in [0, 1] */
	double depth;
	double grain;
};

struct sim_world;

/* Create the world. cache_dir (may be NULL) holds the nacre tables the sim camera renders with.
 * Returns 0, -EINVAL, -ENOMEM. */
int sim_world_create(struct sim_world **world, const struct sim_geometry *geometry,
		     const struct sim_population *population, const char *cache_dir);
void sim_world_destroy(struct sim_world *world);

/* The truth of a pearl the feeder handed out: 0 or -ENOENT. */
int sim_world_truth(struct sim_world *world, uint64_t pearl_id, struct sim_pearl_truth *truth);

#endif
