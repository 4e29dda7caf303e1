// The exit codes of every rpgpe binary (the CLI and the daemons):
//   0  success (or --help / --version);
//   1  the operation failed: a job failed, the coordinator is unreachable, a
//      daemon cannot listen or open its store;
//   2  bad input: an unknown flag or subcommand, an invalid flag value or
//      job spec (the message names the flag or field).
// `rpgpe watch` exits 0 only when the job succeeded.
#ifndef RPGPE_COMMON_EXIT_CODES_H_
#define RPGPE_COMMON_EXIT_CODES_H_

namespace rpgpe {

inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;
inline constexpr int kExitUsage = 2;

}  // namespace rpgpe

#endif  // RPGPE_COMMON_EXIT_CODES_H_
