/* pearlrig lights: switch the rig's lights to a pattern (held until a signal or --for), or off. */
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "cli.h"
#include "commands.h"
#include "signals.h"
#include "station.h"

static const char lights_usage[] =
	"Usage: pearlrig lights --rig FILE --set PATTERN|off [--for SECONDS]\n"
	"\n"
	"Switches the rig's lights to one of its [pattern NAME] sections and holds them there\n"
	"until SIGINT/SIGTERM (Ctrl-C) or for --for SECONDS, then switches them off: the GPIO\n"
	"lines are only held while pearlrig runs. --set off switches every channel off and exits.\n"
	"Prints the state read back from the lights as JSON on stdout.\n"
	"\n"
	"  --rig FILE       the rig configuration\n"
	"  --set NAME|off   the pattern\n"
	"  --for SECONDS    hold for this long instead of until a signal (0 = set and exit)\n"
	"Exit: 0 done, 2 bad options/config or unknown pattern, 3 the lights failed.\n";

static void print_state(const char *name, const double *power, int count)
{
	printf("{\"pattern\":\"%s\",\"power\":[", name);
	for (int i = 0; i < count; i++)
		printf("%s%.6g", i ? "," : "", power[i]);
	printf("]}\n");
	fflush(stdout);
}

int cmd_lights(int argc, char **argv)
{
	enum { O_RIG = 256, O_SET, O_FOR };
	static const struct option longopts[] = {
		{ "rig", required_argument, NULL, O_RIG },
		{ "set", required_argument, NULL, O_SET },
		{ "for", required_argument, NULL, O_FOR },
		{ "help", no_argument, NULL, 'h' },
		{ NULL, 0, NULL, 0 },
	};
	const char *rig_path = NULL, *set = NULL;
	double hold_s = -1, power[HAL_MAX_CHANNELS] = { 0 };
	struct rig_config *cfg;
	struct rig rig;
	char err[1024], cache_buf[4096];
	int c, ret, pattern = -1, exit_code = PEARLRIG_EXIT_OK;

	optind = 1;
	while ((c = cli_getopt("lights", argc, argv, ":h", longopts)) != -1) {
		switch (c) {
		case 'h':
			fputs(lights_usage, stdout);
			return PEARLRIG_EXIT_OK;
		case O_RIG:
			rig_path = optarg;
			break;
		case O_SET:
			set = optarg;
			break;
		case O_FOR:
			if (cli_parse_double("lights", "--for", optarg, 0, 1e7, &hold_s))
				return PEARLRIG_EXIT_BAD_INPUT;
			break;
		default:
			return PEARLRIG_EXIT_BAD_INPUT;
		}
	}
	if (optind < argc) {
		cli_error("lights", "unexpected argument '%s' (see --help)", argv[optind]);
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	if (!rig_path || !set) {
		cli_error("lights", "%s is required (see --help)", rig_path ? "--set" : "--rig FILE");
		return PEARLRIG_EXIT_BAD_INPUT;
	}
	ret = station_load_config("lights", rig_path, &cfg);
	if (ret)
		return ret;
	if (strcasecmp(set, "off")) {
		pattern = rig_config_find_pattern(cfg, set);
		if (pattern < 0) {
			cli_error("lights", "--set: %s has no [pattern %s]", cfg->path, set);
			exit_code = PEARLRIG_EXIT_BAD_INPUT;
			goto out_free;
		}
	}
	signals_install();
	ret = rig_open(&rig, cfg, RIG_LIGHTS, cli_cache_dir(cache_buf, sizeof(cache_buf)), err,
		       sizeof(err));
	if (ret) {
		cli_error("lights", "%s", err);
		exit_code = station_open_exit(ret);
		goto out_free;
	}
	ret = rig_set_pattern(&rig, pattern, err, sizeof(err));
	if (!ret)
		ret = rig.lights.ops->get(&rig.lights, power);
	if (ret) {
		cli_error("lights", "%s", err[0] ? err : rig.lights.error);
		exit_code = PEARLRIG_EXIT_HARDWARE;
		goto out_close;
	}
	print_state(pattern >= 0 ? set : "off", power, rig.lights.channel_count);
	if (pattern >= 0 && hold_s != 0) {
		if (hold_s < 0) {
			fprintf(stderr, "pearlrig lights: %s on; Ctrl-C (SIGINT) or SIGTERM switches "
				"the lights off\n", set);
			while (!signals_stop_requested)
				rig_sleep_ms(1000);
		} else {
			rig_sleep_ms((int)(hold_s * 1000 + 0.5));
		}
	}
out_close:
	rig_close(&rig); /* every channel off */
	if (pattern >= 0)
		fprintf(stderr, "pearlrig lights: off\n");
out_free:
	free(cfg);
	return exit_code;
}
