// `rpgpe render`: paints strokes with a learned brush policy.
//
//   rpgpe render (--job ID [--coordinator HOST:PORT] | --result FILE | --theta V,...)
//                [--shapes FILE | --set train|test] [--shape NAME]...
//                [--out strokes.png] [--trajectory trajectory.png]
//                [--width W] [--height H] [--ink RRGGBB] [--paper RRGGBB]
//                [--bristles K] [--texture-seed S] [--seed S] [--max-steps N]
//                [--layout grid|as-is]
//
// The policy is the mean eta of a finished job (fetched from the
// coordinator, which also gives the job's environment parameters) or of a
// result file (the JSON of `rpgpe result ID --output json` or the last line
// of `rpgpe local --output json`). Shapes come from a shape file
// (docs/brush.md; laid out as-is by default, e.g. the strokes of a word) or
// a built-in set (default: the test set, laid out in a grid). Exit codes:
// 0 done, 1 the coordinator or a file failed, 2 bad flags.
#ifndef RPGPE_CLIENT_COMMANDS_RENDER_COMMAND_H_
#define RPGPE_CLIENT_COMMANDS_RENDER_COMMAND_H_

#include <CLI/CLI.hpp>

namespace rpgpe {

void RegisterRenderCommand(CLI::App& app);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMANDS_RENDER_COMMAND_H_
