/* pearlrig: the command-line entry point. Each command lives in its own cmd_*.c. */
#include <stdio.h>
#include <string.h>

#include "cli.h"
#include "commands.h"

static const struct pearlrig_command commands[] = {
	{ "inspect", "run the inspection station: feed, light, grab, measure, store each pearl",
	  cmd_inspect },
	{ "lights", "switch the rig's lights to a pattern, or off", cmd_lights },
	{ "capture", "grab one frame under one lighting pattern", cmd_capture },
	{ "calibrate", "mm per pixel from a reference ball, a flat field from a white target",
	  cmd_calibrate },
	{ "grade", "grade one pearl from a folder of its frames (analysis-by-synthesis)",
	  cmd_grade },
	{ "references", "render and grade reference pearls at the grade table's bounds",
	  cmd_references },
	{ "evaluate", "grade a fresh simulated population and score it against the truth",
	  cmd_evaluate },
	{ "db-check", NULL, cmd_db_check }, /* hidden: integrity of a results database */
	{ "brdf", "the subsurface blur's BRDF: Monte Carlo or the layered approximation",
	  cmd_brdf },
	{ "film", "reflectance and transmittance of a multilayer stack file", cmd_film },
	{ "nacre", "the default nacre's spectrum, colour and tables", cmd_nacre },
	{ "render", "render a synthetic pearl, its components, or a pearl onto a photo",
	  cmd_render },
	{ "optimize", "choose the lighting by simulation: a plan with the smallest grading bound",
	  cmd_optimize },
};

static void usage(FILE *out)
{
	fprintf(out, "Usage: pearlrig <command> [options]\n"
		     "       pearlrig <command> --help\n\n"
		     "Pearlrig inspects, simulates and grades pearls.\n\nCommands:\n");
	for (size_t i = 0; i < sizeof(commands) / sizeof(commands[0]); i++)
		if (commands[i].summary)
			fprintf(out, "  %-10s %s\n", commands[i].name, commands[i].summary);
	fprintf(out, "\nExit status: 0 success, 1 failed, 2 bad input, 3 hardware fault, "
		     "4 internal error.\n");
}

int main(int argc, char **argv)
{
	if (argc < 2) {
		usage(stderr);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!strcmp(argv[1], "--help") || !strcmp(argv[1], "-h") || !strcmp(argv[1], "help")) {
		usage(stdout);
		return PEARLRIG_EXIT_OK;
	}
	for (size_t i = 0; i < sizeof(commands) / sizeof(commands[0]); i++) {
		if (!strcmp(argv[1], commands[i].name))
			return commands[i].run(argc - 1, argv + 1);
	}
	fprintf(stderr, "pearlrig: unknown command '%s' (see pearlrig --help)\n", argv[1]);
	return PEARLRIG_EXIT_BAD_INPUT;
}
