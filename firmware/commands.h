/* The commands pearlrig dispatches to; argv[0] is the command name. Each returns an exit
 * status from enum pearlrig_exit. */
#ifndef PEARLRIG_COMMANDS_H
#define PEARLRIG_COMMANDS_H

int cmd_brdf(int argc, char **argv);
int cmd_film(int argc, char **argv);
int cmd_nacre(int argc, char **argv);
int cmd_render(int argc, char **argv);
int cmd_inspect(int argc, char **argv);
int cmd_lights(int argc, char **argv);
int cmd_capture(int argc, char **argv);
int cmd_calibrate(int argc, char **argv);
int cmd_optimize(int argc, char **argv);
int cmd_grade(int argc, char **argv);
int cmd_references(int argc, char **argv);
int cmd_evaluate(int argc, char **argv);
int cmd_db_check(int argc, char **argv); /* hidden: for the whole-rig tests */

#endif
