// The exit codes of every rpgpe binary (the CLI and the daemons); the table
// of what each binary returns when is docs/cli.md:
//   0  success (or --help, `rpgpe help`, --version; a daemon's clean
//      shutdown after SIGTERM, SIGINT or SIGHUP);
//   1  the operation failed: a job failed or was cancelled (`rpgpe watch`),
//      the coordinator is unreachable or refused the call, a daemon cannot
//      listen or open its store;
//   2  bad input (usage): an unknown flag or subcommand, an invalid flag
//      value or job spec (the message names the flag or field), for the CLI
//      and the daemons alike (CLI11's own codes are never returned).
// `rpgpe watch` exits 0 only when the job succeeded.
#ifndef RPGPE_COMMON_EXIT_CODES_H_
#define RPGPE_COMMON_EXIT_CODES_H_

namespace rpgpe {

inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;
inline constexpr int kExitUsage = 2;

}  // namespace rpgpe

#endif  // RPGPE_COMMON_EXIT_CODES_H_
