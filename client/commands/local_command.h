// `rpgpe local`: trains one job in this process.
//
//   rpgpe local [job flags | --spec FILE] [--threads K] [--output text|json]
//               [--trace FILE]
//
// Prints one line per iteration (output.h) as it goes, then the final test
// return (text: "test return over E episodes: R" plus eta/tau; json: the
// ResultToJson object). The output depends only on the job spec, never on
// --threads (timing fields aside). Exit codes: 0 done, 1 training failed,
// 2 bad input.
#ifndef RPGPE_CLIENT_COMMANDS_LOCAL_COMMAND_H_
#define RPGPE_CLIENT_COMMANDS_LOCAL_COMMAND_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterLocalCommand(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_LOCAL_COMMAND_H_
