/* The simulated rig's shared state: what the simulated lights, camera and feeder agree on —
 * the rig's geometry, which LEDs are on, the pearl in front of the camera, and the truth of
 * every pearl the feeder handed out. Thread-safe: the station may grab the next pearl's
 * frames while it analyses the last. */
#ifndef PEARLRIG_SIM_WORLD_H
#define PEARLRIG_SIM_WORLD_H

#include <stdbool.h>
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
	/* added: an optional backlight, a diffuse panel under the seat filling the camera's view
	 * behind the pearl (a real rig: an LED panel under a diffuser on one light channel).
	 * Light channel backlight_channel (< led_count) drives it instead of an LED (its
	 * leds[] entry is not rendered); at drive p the camera sees p × backlight_rgb (radiance,
	 * linear RGB, in the LEDs' units) wherever the pearl does not cover it, so the pearl is
	 * a dark silhouette. The little light the panel throws on the pearl (through the nacre,
	 * in its mirror) is neglected: the pearl is lit by the LEDs alone. */
	bool backlight;             /* false: no backlight (every channel is an LED) */
	int backlight_channel;
	double backlight_rgb[3];    /* >= 0; sim_geometry_default: 1, 1, 1 */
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
	/* added: the sim pearls' nacre periods (0 = SIM_NACRE_PERIODS); fewer periods make
	 * cheaper tables (tests) */
	int nacre_periods;
};

/* added: the body-colour families the population draws from */
enum sim_body_family {
	SIM_BODY_WHITE,
	SIM_BODY_CREAM,
	SIM_BODY_ROSE,
	SIM_BODY_GOLDEN,
	SIM_BODY_DARK,
	SIM_BODY_FAMILY_COUNT
};

/* Everything that made one simulated pearl: its render parameters and nacre. */
struct sim_pearl_truth {
	uint64_t id;                /* index + 1 (0 is never a pearl) */
	struct render_pearl pearl;  /* tables pointer is not part of the truth: NULL */
	struct nacre nacre;
	double luster;              /* the control values it was drawn with, in [0, 1] */
	double depth;
	double grain;
	/* added */
	uint64_t index;             /* its draw index in the population (0, 1, ...) */
	uint64_t seed;              /* the population seed it was drawn with */
	enum sim_body_family family;
	int bin;                    /* the bin it was ejected to, -1 until then */
};

struct sim_world;

/* Create the world. cache_dir (may be NULL) holds the nacre tables the sim camera renders with.
 * Returns 0, -EINVAL, -ENOMEM. */
int sim_world_create(struct sim_world **world, const struct sim_geometry *geometry,
		     const struct sim_population *population, const char *cache_dir);
void sim_world_destroy(struct sim_world *world);

/* The truth of a pearl the feeder handed out: 0 or -ENOENT. */
int sim_world_truth(struct sim_world *world, uint64_t pearl_id, struct sim_pearl_truth *truth);

/* ---- added ----------------------------------------------------------------------------- */

/* The sim pearls' nacre and the table sampling the sim camera renders with: cheaper than
 * nacre_table_spec_default (31 angles, 8 disorder samples, 200 periods: about 1 s a table on
 * two cores instead of 9 s, built once per distinct nacre and kept in the cache dir). */
#define SIM_NACRE_PERIODS 200
#define SIM_TABLE_ANGLE_COUNT 31
#define SIM_TABLE_SAMPLES 8
void sim_table_spec(struct nacre_table_spec *spec);

/* The default rig: a 25 mm lens with a 6.4 mm wide sensor 100 mm above the seat (about 25 mm
 * of field across), four 5 mm LEDs at 45° elevation 56.6 mm from the seat, one each side,
 * power such that each gives irradiance 1 at the seat, D65; a dim enclosure; no backlight
 * (backlight_rgb 1, 1, 1 for when one is switched on). */
void sim_geometry_default(struct sim_geometry *geometry);
/* 100 pearls, seed 1, 6–10 mm, aragonite 300–420 nm in 10 nm steps, 20 % off-round,
 * blemishes up to 0.05 /mm², 0.5 mm jitter, SIM_NACRE_PERIODS. */
void sim_population_default(struct sim_population *population);
/* The sim camera's settings of a camera_config (driver "sim", 640 × 480, RGB24 and the
 * sensor_model_default values, seed 1, no faults). Sim camera fields left 0 by a config
 * take these values at open too (bit_depth, full_well_e, width, height). */
void sim_camera_config_default(struct camera_config *cfg);

const char *sim_body_family_name(enum sim_body_family family);

/* Pure: the pearl drawn as `index` from the population with `seed` (population->seed is not
 * read). Depends on (seed, index) and the population's ranges only. */
void sim_population_draw(const struct sim_population *population, uint64_t seed,
			 uint64_t index, struct sim_pearl_truth *truth);

/* The render scene of a pearl: defaults, its controls (which also set the blur), then its
 * render parameters (tables NULL: the caller sets them). Camera and lights are left default. */
void sim_pearl_scene(const struct sim_pearl_truth *truth, struct render_scene *scene);

/* What sim_world_create checks, with a message naming the bad field: 0 or -EINVAL. */
int sim_world_check(const struct sim_geometry *geometry, const struct sim_population *population,
		    char *err, size_t err_len);

/* Immutable after create. */
const struct sim_geometry *sim_world_geometry(const struct sim_world *world);
const struct sim_population *sim_world_population(const struct sim_world *world);

/* The drive of each LED channel, [0, 1]; channels past count are set to 0. Returns 0 or
 * -EINVAL (count not 0..led_count, a power not in [0, 1]). */
int sim_world_set_lights(struct sim_world *world, int count, const double *power);
/* power[HAL_MAX_CHANNELS] */
void sim_world_get_lights(struct sim_world *world, double *power);

/* The tables for a nacre under sim_table_spec: from the in-memory cache, else from the cache
 * dir or built (and stored there). The pointer stays valid until the world is destroyed.
 * Returns 0, -EINVAL, -ENOMEM (message in err). */
int sim_world_tables(struct sim_world *world, const struct nacre *nacre,
		     const struct nacre_tables **tables, char *err, size_t err_len);
/* How many distinct tables the in-memory cache holds. */
int sim_world_table_count(struct sim_world *world);

/* Record a pearl's truth (its bin set to -1) and seat it in front of the camera, building
 * its tables first if needed. Returns 0, -EINVAL, -ENOMEM (message in err). */
int sim_world_place(struct sim_world *world, const struct sim_pearl_truth *truth, char *err,
		    size_t err_len);
/* The seated pearl leaves for `bin` (recorded in its truth); the seat is then empty.
 * *pearl_id (may be NULL) gets its id. Returns 0 or -ENOENT (no pearl in place). */
int sim_world_eject(struct sim_world *world, int bin, uint64_t *pearl_id);
/* How many pearls' truths are recorded. */
int sim_world_pearl_count(struct sim_world *world);

/* A consistent snapshot of what the camera sees now. */
struct sim_view {
	bool pearl_present;
	struct sim_pearl_truth truth;       /* valid when pearl_present */
	const struct nacre_tables *tables;  /* its tables, valid until the world is destroyed */
	double power[HAL_MAX_CHANNELS];     /* drive of each LED channel */
};
void sim_world_view(struct sim_world *world, struct sim_view *view);

/* added: the drive of the geometry's backlight in power[] (a channel array as in sim_view),
 * 0 when it has none. */
double sim_geometry_backlight_drive(const struct sim_geometry *geometry, const double *power);
/* Whether light channel c is an LED of the geometry (in range and not the backlight). */
bool sim_geometry_is_led(const struct sim_geometry *geometry, int c);

#endif
