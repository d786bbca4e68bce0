/* pearlrig calibrate: mm per pixel from a reference ball, a flat field from a white target. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "commands.h"
#include "signals.h"
#include "station.h"
#include "vision.h"

static const char calibrate_usage[] =
	"Usage: pearlrig calibrate --rig FILE --ball-mm D [--white]\n"
	"       pearlrig calibrate --rig FILE --white\n"
	"\n"
	"Derives the rig's scale (mm per pixel) from a reference ball of diameter D mm on the\n"
	"seat, imaged under the plan's measuring step ([plan] measure: the backlit silhouette\n"
	"when the plan has one, else the first step) and measured as inspect measures pearls;\n"
	"with --white, a flat-field correction from a uniform white target filling the view,\n"
	"imaged under the first step (exposed automatically to half scale). Both are written\n"
	"to the calibration file the config's [calibration] file names (the flat field as a\n"
	"PFM beside it, or where [calibration] flat_field says); inspect, capture and calibrate\n"
	"itself then apply them. With --white and --ball-mm the white target is taken first\n"
	"and the ball's frame is flat-fielded before it is measured.\n"
	"\n"
	"With the simulated rig the reference ball is a white sim sphere of diameter D seated\n"
	"in the world, and the white target is the empty seat's uniformly lit enclosure.\n"
	"\n"
	"  --rig FILE    the rig configuration (its [calibration] file must be set)\n"
	"  --ball-mm D   the reference ball's diameter in mm (0.5 to 40)\n"
	"  --white       also take the flat field from a white target\n"
	"Prints {\"mm_per_px\":...,\"flat_field\":...,\"file\":...} on stdout.\n"
	"Exit: 0 done, 1 no ball or target found, 2 bad options/config, 3 the rig failed.\n";

#define WHITE_TARGET_LEVEL 0.5
#define WHITE_TRIES 8

static double mean_level(const struct image *img)
{
	size_t n = (size_t)img->width * img->height * img->channels;
	double sum = 0;

	for (size_t i = 0; i < n; i++)
		sum += img->pixels[i];
	return n ? sum / n : 0;
}

/* Grab the white target with the plan's first pattern, exposing to about half scale. */
static int take_white(struct rig *rig, struct image *gain_map, bool *hw, char *err,
		      size_t err_len)
{
	struct rig_step step = rig->cfg->steps[0];
	struct camera_frame frame = { 0 };
	double level = 0;
	int ret = 0, attempts = 0;

	for (int i = 0; i < WHITE_TRIES; i++) {
		double f;

		ret = rig_capture(rig, &step, &frame, &attempts, err, err_len);
		if (ret) {
			*hw = ret != -EINTR;
			goto out_free;
		}
		level = mean_level(&frame.rgb);
		if (fabs(level - WHITE_TARGET_LEVEL) < 0.05)
			break;
		f = level > 1e-4 ? WHITE_TARGET_LEVEL / level : 100;
		f = f > 100 ? 100 : f < 0.05 ? 0.05 : f;
		if (level > 0.95)
			f = 0.3; /* saturated: the level says little */
		step.exposure_us *= f;
		if (step.exposure_us > 1e7 && step.gain < 64) {
			step.gain *= step.exposure_us / 1e7;
			step.exposure_us = 1e7;
		}
	}
	if (fabs(level - WHITE_TARGET_LEVEL) > 0.25) {
		snprintf(err, err_len, "white target: mean level %.3f of full scale even at %g us, "
			 "gain %g: is the target in place and lit?", level, step.exposure_us,
			 step.gain);
		ret = -ENOENT;
		goto out_free;
	}
	ret = vision_flat_field(&frame.rgb, gain_map);
	if (ret)
		snprintf(err, err_len, "white target: cannot derive a flat field: %s",
			 strerror(-ret));
	else
		fprintf(stderr, "pearlrig calibrate: white target at %g us, gain %g: level %.3f\n",
			step.exposure_us, step.gain, level);
out_free:
	image_free(&frame.rgb);
	return ret;
}

/* Where the flat field goes: the config's flat_field, else beside the calibration file. */
static void flat_path_for(const struct rig_config *cfg, char *out, size_t len)
{
	size_t n = strlen(cfg->calibration_path);

	if (cfg->flat_field_path[0]) {
		snprintf(out, len, "%s", cfg->flat_field_path);
		return;
	}
	if (n > 4 && !strcmp(cfg->calibration_path + n - 4, ".ini"))
		n -= 4;
	snprintf(out, len, "%.*s-flat.pfm", (int)n, cfg->calibration_path);
}

int cmd_calibrate(int argc, char **argv)
{
	enum { O_RIG = 256, O_BALL, O_WHITE };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "ball-mm", required_argument, NULL, O_BALL },
		{ "white", no_argument, NULL, O_WHITE },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *rig_path = NULL, *outline;
	double ball_mm = 0, mm_per_px;
	struct image flat = { 0 };
	struct rig_config *cfg;
	struct rig rig;
	char err[1024], cache_buf[4096], flat_path[RIG_PATH_LEN + 16] = "";
	int c, ret, white = 0, exit_code = PEARLRIG_EXIT_OK;
	bool hw = false;

	optind = 1;
	while ((c = cli_getopt("calibrate", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(calibrate_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_BALL:
			if (cli_parse_double("calibrate", "--ball-mm", optarg, 0.5, 40, &ball_mm))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		case O_WHITE:
			white = 1;
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (optind < argc) {
		cli_error("calibrate", "unexpected argument '%s' (see --help)", argv[optind]);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!rig_path || (!ball_mm && !white)) {
		cli_error("calibrate", "%s is required (see --help)",
			  !rig_path ? "--rig FILE" : "--ball-mm D (or --white)");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	ret = station_load_config("calibrate", rig_path, &cfg);
	if (ret)
		return ret;
	if (!cfg->calibration_path[0]) {
		cli_error("calibrate", "%s: [calibration] file = FILE is not set: there is nowhere "
			  "to write the calibration", cfg->path);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	if (!cfg->step_count) {
		cli_error("calibrate", "%s: [plan] has no steps: calibrate images with the plan's "
			  "steps", cfg->path);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	mm_per_px = cfg->calibration_loaded || cfg->mm_per_px > 0 ? cfg->mm_per_px : 0;
	outline = cfg->calibration_outline;
	if (!white && cfg->flat_field_path[0])
		snprintf(flat_path, sizeof(flat_path), "%s", cfg->flat_field_path);
	signals_install();
	/* the camera without the old flat field when a new one is being made */
	if (white) {
		static struct rig_config fresh;

		fresh = *cfg;
		fresh.flat_field_path[0] = '\0';
		ret = rig_open(&rig, &fresh, RIG_LIGHTS | RIG_CAMERA,
			       cli_cache_dir(cache_buf, sizeof(cache_buf)), err, sizeof(err));
	} else {
		ret = rig_open(&rig, cfg, RIG_LIGHTS | RIG_CAMERA,
			       cli_cache_dir(cache_buf, sizeof(cache_buf)), err, sizeof(err));
	}
	if (ret) {
		cli_error("calibrate", "%s", err);
		exit_code = station_open_exit(ret);
		goto out_free;
	}
	if (white) {
		ret = take_white(&rig, &flat, &hw, err, sizeof(err));
		if (ret)
			goto out_fail;
		flat_path_for(cfg, flat_path, sizeof(flat_path));
		ret = image_write_pfm(&flat, flat_path);
		if (ret) {
			snprintf(err, sizeof(err), "%s: %s", flat_path, strerror(-ret));
			goto out_fail;
		}
	}
	if (ball_mm > 0) {
		ret = rig_calibrate_scale(&rig, ball_mm, white ? &flat : &rig.flat_field,
					  &mm_per_px, &hw, err, sizeof(err));
		if (ret)
			goto out_fail;
	}
	rig_close(&rig);
	/* the frame the scale comes from: now the measuring step's, else the old file's */
	if (ball_mm > 0)
		outline = cfg->patterns[cfg->steps[cfg->measure_step].pattern].name;
	ret = rig_config_write_calibration_outline(cfg->calibration_path, mm_per_px, flat_path,
						   outline, err, sizeof(err));
	if (ret) {
		cli_error("calibrate", "%s", err);
		exit_code = PEARLRIG_EXIT_FAILED;
		goto out_free;
	}
	printf("{\"mm_per_px\":%.9g,\"flat_field\":", mm_per_px);
	if (flat_path[0])
		printf("\"%s\"", flat_path);
	else
		printf("null");
	printf(",\"file\":\"%s\"}\n", cfg->calibration_path);
	fprintf(stderr, "pearlrig calibrate: wrote %s%s%s\n", cfg->calibration_path,
		ball_mm > 0 ? " (scale from the reference ball)" : "",
		white ? " (flat field from the white target)" : "");
	goto out_free;
out_fail:
	rig_close(&rig);
	cli_error("calibrate", "%s", err);
	exit_code = hw ? PEARLRIG_EXIT_HARDWARE : PEARLRIG_EXIT_FAILED;
out_free:
	image_free(&flat);
	free(cfg);
	return exit_code;
}
