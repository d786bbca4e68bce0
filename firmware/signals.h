/* SIGINT and SIGTERM ask the running command to stop cleanly: the handler only sets a flag
 * (sigaction, no SA_RESTART, so sleeps and polls wake up early); the station checks it between
 * steps. A second signal of the same kind while stopping is not fatal either. */
#ifndef PEARLRIG_SIGNALS_H
#define PEARLRIG_SIGNALS_H

#include <signal.h>

extern volatile sig_atomic_t signals_stop_requested; /* the signal number, 0 = none */

/* Install the handlers. Returns 0 or -errno. */
int signals_install(void);

#endif
