// `rpgpe evaluate`: the mean discounted return of one deterministic policy.
//
//   rpgpe evaluate --env NAME --theta V1,V2,... [--episodes E=100] [--seed S=1]
//                  [--horizon T] [--discount G] [--env-param K=V]...
//                  [--max-force F] [--features KIND] [--bias BOOL]
//                  [--output text|json]
//
// Episode e (0 <= e < E) runs theta with RandomStream(seed, 0, e,
// StreamId::kTestRollout); the result is the mean of the E returns. Horizon,
// discount, features and bias default to the environment's, as for a job.
// Prints "mean return over E episodes: R" (text) or
// {"episodes":E,"mean_return":R} (json). Exit codes: 0 done, 1 a rollout
// failed (non-finite environment values), 2 bad input (e.g. "theta: must
// have d = 12 entries for mountain-car's policy, got 3").
#ifndef RPGPE_CLIENT_COMMANDS_EVALUATE_COMMAND_H_
#define RPGPE_CLIENT_COMMANDS_EVALUATE_COMMAND_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterEvaluateCommand(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_EVALUATE_COMMAND_H_
