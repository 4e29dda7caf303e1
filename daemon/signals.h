// Termination signals for the daemons: block SIGTERM/SIGINT before any
// thread starts (threads inherit the mask), then wait for one of them on the
// main thread with sigwait, so shutdown runs as ordinary code, not inside a
// signal handler.
#ifndef RPGPE_DAEMON_SIGNALS_H_
#define RPGPE_DAEMON_SIGNALS_H_

namespace rpgpe {

// Blocks SIGTERM, SIGINT and SIGHUP for this thread and the ones it creates later.
void BlockTerminationSignals();

// Waits until one of the blocked signals arrives and returns its number.
int WaitForTerminationSignal();

}  // namespace rpgpe

#endif  // RPGPE_DAEMON_SIGNALS_H_
