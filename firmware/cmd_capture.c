/* pearlrig capture: one frame under one pattern, as PNG, JPEG or PFM. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "commands.h"
#include "image.h"
#include "signals.h"
#include "station.h"
#include "vision.h"

static const char capture_usage[] =
	"Usage: pearlrig capture --rig FILE --pattern NAME --out FILE.png|FILE.jpg|FILE.pfm\n"
	"                        [--exposure-us X] [--gain G] [--raw] [--jpeg-quality Q]\n"
	"\n"
	"Sets the lights to the pattern, grabs one frame and writes it by the extension, in any\n"
	"case: .png as 8-bit sRGB, .jpg or .jpeg as 8-bit sRGB JPEG (quality 95, or Q), .pfm as\n"
	"linear float. With a simulated feeder the next pearl of the\n"
	"population is seated first (a real rig captures whatever is on the seat). The lights are\n"
	"off again when it exits.\n"
	"\n"
	"  --rig FILE        the rig configuration\n"
	"  --pattern NAME    one of its [pattern NAME] sections\n"
	"  --out FILE        where to write the frame\n"
	"  --exposure-us X   exposure (default: the plan step using the pattern, else 10000)\n"
	"  --gain G          analogue gain (default: that step's, else 1)\n"
	"  --raw             do not apply the calibration's flat field\n"
	"  --jpeg-quality Q  JPEG quality, an integer 1..100 (default 95; lower is smaller and\n"
	"                    coarser); only with a .jpg or .jpeg --out\n"
	"Exit: 0 done, 2 bad options/config, 3 the rig failed.\n";

/* The image type of --out, by its extension; -EINVAL after the message for an unknown one, or
 * for --jpeg-quality (its text, NULL when not given) with an --out that is not a JPEG. Both
 * are refused before the rig is opened. */
static int capture_out_kind(const char *out, const char *jpeg_quality_text,
			    enum image_file_kind *kind)
{
	*kind = image_file_kind(out);
	if (*kind == IMAGE_FILE_UNKNOWN) {
		cli_error("capture", "--out %s: unknown image type (use .png, .jpg, .jpeg or .pfm)",
			  out);
		return -EINVAL;
	}
	if (jpeg_quality_text && *kind != IMAGE_FILE_JPEG) {
		cli_error("capture", "--jpeg-quality %s: --out %s is not a JPEG (use .jpg or .jpeg)",
			  jpeg_quality_text, out);
		return -EINVAL;
	}
	return 0;
}

int cmd_capture(int argc, char **argv)
{
	enum { O_RIG = 256, O_PATTERN, O_OUT, O_EXPOSURE, O_GAIN, O_RAW, O_JPEG_QUALITY };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "pattern", required_argument, NULL, O_PATTERN },
		{ "out", required_argument, NULL, O_OUT },
		{ "exposure-us", required_argument, NULL, O_EXPOSURE },
		{ "gain", required_argument, NULL, O_GAIN },
		{ "raw", no_argument, NULL, O_RAW },
		{ "jpeg-quality", required_argument, NULL, O_JPEG_QUALITY },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *rig_path = NULL, *pattern_name = NULL, *out = NULL;
	const char *jpeg_quality_text = NULL; /* as given, for the messages; NULL: not given */
	double exposure_us = 0, gain = 0;
	struct camera_frame frame = { 0 };
	struct rig_config *cfg;
	struct rig rig;
	struct rig_step step;
	char err[1024], cache_buf[4096];
	int c, ret, raw = 0, attempts = 0, exit_code = PEARLRIG_EXIT_OK;
	int jpeg_quality = IMAGE_JPEG_QUALITY_DEFAULT;
	unsigned parts = RIG_LIGHTS | RIG_CAMERA;
	enum image_file_kind out_kind;

	optind = 1;
	while ((c = cli_getopt("capture", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(capture_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_PATTERN:
			pattern_name = optarg;
			break;
		case O_OUT:
			out = optarg;
			break;
		case O_EXPOSURE:
			if (cli_parse_double("capture", "--exposure-us", optarg, 1, 1e7, &exposure_us))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		case O_GAIN:
			if (cli_parse_double("capture", "--gain", optarg, 0.1, 256, &gain))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		case O_RAW:
			raw = 1;
			break;
		case O_JPEG_QUALITY:
			if (cli_parse_int("capture", "--jpeg-quality", optarg, IMAGE_JPEG_QUALITY_MIN,
					  IMAGE_JPEG_QUALITY_MAX, &jpeg_quality))
				return PEARLRIG_EXIT_BAD_INPUT;
			jpeg_quality_text = optarg;
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (optind < argc) {
		cli_error("capture", "unexpected argument '%s' (see --help)", argv[optind]);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!rig_path || !pattern_name || !out) {
		cli_error("capture", "%s is required (see --help)",
			  !rig_path ? "--rig FILE" : !pattern_name ? "--pattern NAME" : "--out FILE");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (capture_out_kind(out, jpeg_quality_text, &out_kind))
		return PEARLRIG_EXIT_BAD_INPUT;
	ret = station_load_config("capture", rig_path, &cfg);
	if (ret)
		return ret;
	memset(&step, 0, sizeof(step));
	step.pattern = rig_config_find_pattern(cfg, pattern_name);
	if (step.pattern < 0) {
		cli_error("capture", "--pattern: %s has no [pattern %s]", cfg->path, pattern_name);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	step.exposure_us = 10000;
	step.gain = 1;
	for (int i = 0; i < cfg->step_count; i++) {
		if (cfg->steps[i].pattern == step.pattern) {
			step = cfg->steps[i];
			break;
		}
	}
	if (exposure_us > 0)
		step.exposure_us = exposure_us;
	if (gain > 0)
		step.gain = gain;
	if (!strcmp(cfg->feeder.driver, "sim"))
		parts |= RIG_FEEDER;
	signals_install();
	ret = rig_open(&rig, cfg, parts, cli_cache_dir(cache_buf, sizeof(cache_buf)), err,
		       sizeof(err));
	if (ret) {
		cli_error("capture", "%s", err);
		exit_code = station_open_exit(ret);
		goto out_free;
	}
	if (parts & RIG_FEEDER) {
		uint64_t id;

		ret = rig.feeder.ops->next(&rig.feeder, &id, cfg->feeder_timeout_ms);
		if (ret) {
			cli_error("capture", "feeder: %s", rig.feeder.error);
			exit_code = PEARLRIG_EXIT_HARDWARE;
			goto out_close;
		}
	}
	ret = rig_capture(&rig, &step, &frame, &attempts, err, sizeof(err));
	rig_set_pattern(&rig, -1, err + 512, 512);
	if (ret) {
		cli_error("capture", "%s", ret == -EINTR ? "stopped by a signal" : err);
		exit_code = ret == -EINTR ? PEARLRIG_EXIT_FAILED : PEARLRIG_EXIT_HARDWARE;
		goto out_close;
	}
	if (!raw && rig.flat_field.pixels)
		vision_apply_flat_field(&frame.rgb, &rig.flat_field);
	if (out_kind != IMAGE_FILE_PFM)
		ret = image_write_8bit_quality(&frame.rgb, out, jpeg_quality, err, sizeof(err));
	else if ((ret = image_write_pfm(&frame.rgb, out)))
		snprintf(err, sizeof(err), "%s: %s", out, strerror(-ret));
	if (ret) {
		cli_error("capture", "--out %s", err);
		exit_code = PEARLRIG_EXIT_FAILED;
		goto out_close;
	}
	fprintf(stderr, "pearlrig capture: %s: %d x %d, pattern %s, %g us, gain %g%s\n", out,
		frame.rgb.width, frame.rgb.height, pattern_name, step.exposure_us, step.gain,
		!raw && rig.flat_field.pixels ? ", flat field applied" : "");
out_close:
	rig_close(&rig);
	image_free(&frame.rgb);
out_free:
	free(cfg);
	return exit_code;
}
