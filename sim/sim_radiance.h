/* What the sim camera sees before its sensor: the seated pearl's radiance over the enclosure
 * (and the backlight panel, when it is on), under a drive of the geometry's light channels.
 * camera_sim renders its frames with it; benches and tests that make frames without a whole
 * sim rig use it so their frames are the rig's. */
#ifndef PEARLRIG_SIM_RADIANCE_H
#define PEARLRIG_SIM_RADIANCE_H

#include <stdbool.h>
#include <stddef.h>

#include "image.h"
#include "render.h"
#include "sim_world.h"

/* The renderer's output buffers, kept between frames of one size (no allocation a frame). */
struct sim_radiance {
	struct render_output out;
	bool out_ready;
	int width, height;
};

/* Zeroed state; sim_radiance_free releases it. */
void sim_radiance_init(struct sim_radiance *r);
void sim_radiance_free(struct sim_radiance *r);

/* The render scene's camera for the geometry: a pinhole of width × height pixels. */
void sim_radiance_camera(const struct sim_geometry *g, int width, int height,
			 struct render_camera *camera);

/* The enclosure's share of its full-drive radiance under power[channel]: the share of the
 * seat's irradiance from the LEDs (the backlight's channel is not one) that the drive
 * switches on. The fitter's background model takes it too (firmware/grader.c). */
double sim_radiance_enclosure_share(const struct sim_geometry *g, const double *power);

/* The radiance into rad (3 channels, allocated at width × height when empty; else it must be
 * that size): the pearl (NULL truth: the empty seat) composited over the enclosure, lit by
 * power[channel] (HAL_MAX_CHANNELS entries, drives in [0, 1]), and the backlight behind it.
 * Returns 0, -EINVAL, -ENOMEM (message in err). */
int sim_radiance_render(struct sim_radiance *r, const struct sim_geometry *g,
			const struct sim_pearl_truth *truth, const struct nacre_tables *tables,
			const double *power, int width, int height, struct image *rad, char *err,
			size_t err_len);

/* The same pearl composited over what rad holds (a second pearl in the frame, say): rad must
 * be width × height × 3 already. */
int sim_radiance_over(struct sim_radiance *r, const struct sim_geometry *g,
		      const struct sim_pearl_truth *truth, const struct nacre_tables *tables,
		      const double *power, struct image *rad, char *err, size_t err_len);

#endif
