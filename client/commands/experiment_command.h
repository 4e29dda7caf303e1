// `rpgpe experiment`: the paper's experiments (experiments/experiment.h) through a
// coordinator (default) or in-process.
//
//   rpgpe experiment NAME|all [--runs R] [--out DIR] [--seed S]
//                    [--coordinator HOST:PORT | --local] [--jobs K] [--no-plot]
//
// Writes DIR/NAME/... per experiment and DIR/summary.md (the command, the
// machine, wall times, tables, verdicts and figures). Exit codes: 0 done,
// 1 a job or the coordinator failed, 2 bad flags.
#ifndef RPGPE_CLIENT_COMMANDS_EXPERIMENT_COMMAND_H_
#define RPGPE_CLIENT_COMMANDS_EXPERIMENT_COMMAND_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterExperimentCommand(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_EXPERIMENT_COMMAND_H_
