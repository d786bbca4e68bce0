/* pearlrig grade: grade one pearl from a folder holding one image per plan pattern. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "cli.h"
#include "commands.h"
#include "grader.h"
#include "station.h"

static const char grade_usage[] =
	"Usage: pearlrig grade --rig FILE DIR [--references DIR] [--raw] [--format json|text]\n"
	"\n"
	"Grades one pearl by analysis-by-synthesis: finds the physical pearl (diameter, body\n"
	"colour, aragonite thickness, interference, roughness, blur, grain, blemishes) that,\n"
	"rendered under the rig's lights and camera, reproduces the frames, and grades it with the\n"
	"rig's grade table ([grading] table, default grades.ini beside the rig config).\n"
	"\n"
	"DIR holds one image per step of the rig's plan, named <pattern>.png, .jpg or .jpeg (8-bit\n"
	"sRGB, as pearlrig capture and inspect --save-frames write them, or real photos) or\n"
	"<pattern>.pfm (linear float, as pearlrig capture --out X.pfm writes), each the camera's\n"
	"size; the noise model adds the 8-bit files' quantisation. They are taken as flat-field corrected as the station saves them; --raw\n"
	"applies the calibration's flat field first.\n"
	"\n"
	"Prints one JSON object: status (graded, or ungradable with the reason: no-pearl,\n"
	"many-pearls, cut-by-edge, saturated, out-of-focus, high-residual, not-identifiable,\n"
	"bad-input), grade, confidence, factors (size, shape, body_colour, overtone, luster,\n"
	"surface: class and score), parameters (value, stderr, identifiable), residual,\n"
	"measurement, and with --references the distance to each grade's nearest reference pearl\n"
	"(in units of the combined stderr of ln m and blemish density) and whether the nearest\n"
	"reference's grade disagrees with the table's. --format text prints one line instead.\n"
	"\n"
	"  --rig FILE         the rig configuration\n"
	"  --references DIR   reference pearls written by pearlrig references --out DIR\n"
	"  --raw              the images are not flat-field corrected yet\n"
	"  --format F         json (default) or text\n"
	"Exit: 0 graded or ungradable (both are answers), 2 bad options, config or images (a\n"
	"missing image names its pattern and the folder), 4 internal error.\n";

static const char *const image_exts[] = { ".png", ".jpg", ".jpeg", ".pfm", ".PNG", ".JPG",
					  ".JPEG", ".PFM" };

/* DIR/<pattern>.<ext> of the first extension that exists; 0, or -ENOENT. */
static int find_image(const char *dir, const char *pattern, char *path, size_t len)
{
	for (size_t i = 0; i < sizeof(image_exts) / sizeof(image_exts[0]); i++) {
		if (snprintf(path, len, "%s/%s%s", dir, pattern, image_exts[i]) >= (int)len)
			return -ENAMETOOLONG;
		if (access(path, F_OK) == 0)
			return 0;
	}
	return -ENOENT;
}

/* The compression error of the JPEG file at path (jpeg_error_from_memory on its bytes);
 * messages name the file. Returns 0, -EINVAL (unreadable or not a JPEG libjpeg reads),
 * -ENOMEM. */
static int read_jpeg_error(const char *path, struct jpeg_error *e, char *err, size_t err_len)
{
	FILE *fp = fopen(path, "rb");
	unsigned char *data = NULL;
	size_t len = 0, cap = 0;
	char why[512] = "";
	int ret;

	memset(e, 0, sizeof(*e));
	if (!fp) {
		snprintf(err, err_len, "%s: %s", path, strerror(errno));
		return -EINVAL;
	}
	for (;;) {
		size_t got;

		if (len == cap) {
			unsigned char *more = cap > (size_t)1 << 30 ? NULL :
					      realloc(data, cap ? 2 * cap : 1 << 16);

			if (!more) {
				free(data);
				fclose(fp);
				snprintf(err, err_len, "%s: %s", path, cap > (size_t)1 << 30 ?
					 "over 2 GiB: not a camera's JPEG" : "out of memory");
				return cap > (size_t)1 << 30 ? -EINVAL : -ENOMEM;
			}
			data = more;
			cap = cap ? 2 * cap : 1 << 16;
		}
		got = fread(data + len, 1, cap - len, fp);
		len += got;
		if (got == 0)
			break;
	}
	if (ferror(fp)) {
		snprintf(err, err_len, "%s: read error", path);
		free(data);
		fclose(fp);
		return -EINVAL;
	}
	fclose(fp);
	ret = jpeg_error_from_memory(data, len, e, why, sizeof(why));
	free(data);
	if (ret)
		snprintf(err, err_len, "%s: cannot read its JPEG quantisation and coefficients "
			 "for the compression error: %s", path, ret == -ENOMEM ? "out of memory" :
			 why);
	return ret;
}

static void print_text(const struct grader *g, const struct grader_result *r)
{
	if (!r->graded) {
		printf("ungradable: %s\n", r->reason);
		return;
	}
	printf("graded %s (confidence %.2f): %.1f mm %s, body %s, overtone %s, luster %s "
	       "(m %.3f), surface %s (%.3f /mm2), reduced chi2 %.2f\n",
	       g->table.grade[r->grade.grade].name, r->confidence, r->grade.size_mm,
	       vision_shape_name(r->grade.shape), r->grade.body_colour, r->grade.overtone,
	       g->table.luster[r->grade.luster].name, r->inputs.roughness_m,
	       g->table.surface[r->grade.surface].name, r->inputs.blemish_density_per_mm2,
	       r->fit.reduced_chi2);
}

int cmd_grade(int argc, char **argv)
{
	enum { O_RIG = 256, O_REFS, O_RAW, O_FORMAT };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "references", required_argument, NULL, O_REFS },
		{ "raw", no_argument, NULL, O_RAW },
		{ "format", required_argument, NULL, O_FORMAT },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *rig_path = NULL, *dir = NULL, *refs_dir = NULL;
	struct image frames[RIG_MAX_STEPS];
	const struct image *frame_ptrs[RIG_MAX_STEPS];
	/* each JPEG file's compression error (zeroed for PNG and PFM: none) */
	struct jpeg_error jpeg[RIG_MAX_STEPS];
	const struct jpeg_error *jpeg_ptrs[RIG_MAX_STEPS];
	struct grader_references *refs = NULL;
	struct grader_result *result = NULL;
	struct grader *g = NULL;
	struct rig_config *cfg = NULL;
	struct stat st;
	char err[2048], cache_buf[4096];
	int c, ret, raw = 0, text = 0, loaded = 0, exit_code = PEARLRIG_EXIT_OK;
	enum grader_source source = GRADER_SOURCE_SENSOR;

	memset(frames, 0, sizeof(frames));
	memset(jpeg, 0, sizeof(jpeg));
	optind = 1;
	while ((c = cli_getopt("grade", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(grade_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_REFS:
			refs_dir = optarg;
			break;
		case O_RAW:
			raw = 1;
			break;
		case O_FORMAT:
			if (strcmp(optarg, "json") && strcmp(optarg, "text")) {
				cli_error("grade", "--format '%s': use json or text", optarg);
				return PEARLRIG_EXIT_BAD_INPUT;
			}
			text = !strcmp(optarg, "text");
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (optind < argc)
		dir = argv[optind++];
	if (optind < argc) {
		cli_error("grade", "unexpected argument '%s' (one DIR; see --help)", argv[optind]);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!rig_path || !dir) {
		cli_error("grade", "%s is required (see --help)", !rig_path ? "--rig FILE" : "DIR");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (stat(dir, &st)) {
		cli_error("grade", "%s: %s", dir, strerror(errno));
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!S_ISDIR(st.st_mode)) {
		cli_error("grade", "%s: not a directory (DIR holds one image per plan pattern)", dir);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	ret = station_load_config("grade", rig_path, &cfg);
	if (ret)
		return ret;
	if (cfg->step_count < 1) {
		cli_error("grade", "%s: [plan] has no steps", cfg->path);
		exit_code = PEARLRIG_EXIT_BAD_INPUT;
		goto out_free;
	}
	for (int i = 0; i < cfg->step_count; i++)
		for (int j = 0; j < i; j++)
			if (cfg->steps[i].pattern == cfg->steps[j].pattern) {
				cli_error("grade", "%s: pattern %s is in the plan twice: a folder holds "
					  "one image per pattern", cfg->path,
					  cfg->patterns[cfg->steps[i].pattern].name);
				exit_code = PEARLRIG_EXIT_BAD_INPUT;
				goto out_free;
			}

	/* the images first: bad input is found before the nacre bank is built */
	for (int i = 0; i < cfg->step_count; i++) {
		const char *name = cfg->patterns[cfg->steps[i].pattern].name;
		char path[RIG_PATH_LEN + 128];
		int want_w = cfg->camera.width > 0 ? cfg->camera.width : 640;
		int want_h = cfg->camera.height > 0 ? cfg->camera.height : 480;

		if (find_image(dir, name, path, sizeof(path))) {
			cli_error("grade", "%s: no image for the plan's pattern '%s' (%s.png, %s.jpg, "
				  "%s.jpeg or %s.pfm)", dir, name, name, name, name, name);
			exit_code = PEARLRIG_EXIT_BAD_INPUT;
			goto out_free;
		}
		if (image_file_kind(path) == IMAGE_FILE_PFM) {
			ret = image_read_pfm(&frames[i], path, err, sizeof(err));
		} else {
			ret = image_read_8bit(&frames[i], path, err, sizeof(err));
			source = GRADER_SOURCE_8BIT;
		}
		if (ret) {
			cli_error("grade", "%s", err);
			exit_code = ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_BAD_INPUT;
			goto out_free;
		}
		loaded = i + 1;
		jpeg_ptrs[i] = NULL;
		if (image_file_kind(path) == IMAGE_FILE_JPEG) {
			ret = read_jpeg_error(path, &jpeg[i], err, sizeof(err));
			if (ret) {
				cli_error("grade", "%s", err);
				exit_code = ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL :
							     PEARLRIG_EXIT_BAD_INPUT;
				goto out_free;
			}
			jpeg_ptrs[i] = &jpeg[i];
		}
		if (frames[i].width != want_w || frames[i].height != want_h ||
		    frames[i].channels < 3) {
			cli_error("grade", "%s: %d x %d x %d, but the camera of %s gives %d x %d RGB",
				  path, frames[i].width, frames[i].height, frames[i].channels,
				  cfg->path, want_w, want_h);
			exit_code = PEARLRIG_EXIT_BAD_INPUT;
			goto out_free;
		}
		frame_ptrs[i] = &frames[i];
	}

	ret = grader_open(&g, cfg, cli_cache_dir(cache_buf, sizeof(cache_buf)), err, sizeof(err));
	if (ret) {
		cli_error("grade", "%s", err);
		exit_code = ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	if (raw) {
		if (!g->flat_field.pixels) {
			cli_error("grade", "--raw: %s has no flat field to apply ([calibration] "
				  "flat_field; pearlrig calibrate --white)", cfg->path);
			exit_code = PEARLRIG_EXIT_BAD_INPUT;
			goto out_free;
		}
		for (int i = 0; i < cfg->step_count; i++) {
			vision_apply_flat_field(&frames[i], &g->flat_field);
			/* the compression error is scaled by the same map */
			jpeg[i].gain = g->flat_field.pixels;
			jpeg[i].gain_channels = g->flat_field.channels;
		}
	}
	if (refs_dir) {
		refs = malloc(sizeof(*refs));
		if (!refs) {
			exit_code = PEARLRIG_EXIT_INTERNAL;
			goto out_free;
		}
		ret = grader_references_load(g, refs_dir, refs, err, sizeof(err));
		if (ret) {
			cli_error("grade", "--references %s", err);
			exit_code = ret == -ENOMEM ? PEARLRIG_EXIT_INTERNAL : PEARLRIG_EXIT_BAD_INPUT;
			goto out_free;
		}
	}
	result = malloc(sizeof(*result));
	if (!result) {
		cli_error("grade", "out of memory");
		exit_code = PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	ret = grader_grade_frames_jpeg(g, frame_ptrs, jpeg_ptrs, cfg->step_count, source, NULL,
				       refs, result);
	if (ret) {
		cli_error("grade", "%s: %s", dir, result->reason[0] ? result->reason :
			  strerror(-ret));
		exit_code = ret == -EINVAL ? PEARLRIG_EXIT_BAD_INPUT : PEARLRIG_EXIT_INTERNAL;
		goto out_free;
	}
	if (text) {
		print_text(g, result);
	} else {
		grader_print_json(stdout, g, result, refs);
		putchar('\n');
	}
	if (result->graded && result->refs.disagreement)
		fprintf(stderr, "pearlrig grade: the nearest reference (%s) is %s, the table says "
			"%s\n", refs->ref[result->refs.nearest_any].name,
			g->table.grade[refs->ref[result->refs.nearest_any].grade].name,
			g->table.grade[result->grade.grade].name);
	fflush(stdout);
out_free:
	for (int i = 0; i < loaded; i++) {
		image_free(&frames[i]);
		jpeg_error_free(&jpeg[i]);
	}
	free(result);
	free(refs);
	grader_close(g);
	free(cfg);
	return exit_code;
}
