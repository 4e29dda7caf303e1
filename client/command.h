// Plumbing shared by every `rpgpe` subcommand: how a subcommand is added to
// the App, how its run callback reports an exit code, and how main() runs the
// App.
//
// Each subcommand lives in its own file and exposes
//   void RegisterXxxCommand(CLI::App& app);
// which adds the subcommand, its flags, and a run function returning the
// exit code:
//   void RegisterFooCommand(CLI::App& app) {
//     CLI::App* sub = app.add_subcommand("foo", "Does foo");
//     auto options = std::make_shared<FooOptions>(sub);  // binds the flags
//     SetRunCallback(sub, [options] { return RunFoo(*options); });
//   }
//
// Global flags: the connection flags (ConnectionFlags,
// client/coordinator_client.h) and --output are accepted before or after the
// subcommand, with the same meaning:
//   rpgpe --coordinator 127.0.0.1:50051 list  ==  rpgpe list --coordinator 127.0.0.1:50051
// A subcommand registers its own and marks them with MarkGlobalFlag; RunApp
// mirrors each marked flag on the top-level App (same name and help) and,
// when one was given before the subcommand, hands its value to the
// subcommand's flag before the subcommand's own words are parsed (so the
// subcommand's checks and exclusions apply to it). Given in both places,
// the one after the subcommand wins (any flag given twice: the last counts).
// A global flag before a subcommand that does not take it (`rpgpe
// --coordinator H:P local`) is a usage error.
//
// Exit codes: common/exit_codes.h (kExitOk 0, kExitFailure 1, kExitUsage 2;
// docs/cli.md).
#ifndef RPGPE_CLIENT_COMMAND_H_
#define RPGPE_CLIENT_COMMAND_H_

#include <CLI/CLI.hpp>
#include <functional>
#include <iosfwd>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "common/exit_codes.h"

namespace rpgpe {

// Sets up the top-level App: --version, `rpgpe help [COMMAND]` (prints the
// help, exit 0), the help's footer (exit codes, where environments are
// listed), and at most one subcommand (RunApp fails with usage when none is
// given).
void ConfigureApp(CLI::App& app);

// Makes `option` (a flag of a subcommand) a global flag: accepted before the
// subcommand too (see above), shown in the group "Global flags" of the help,
// the last one given counting.
void MarkGlobalFlag(CLI::Option* option);

// Makes `run` the callback of subcommand `sub`: after a successful parse
// selecting `sub`, RunApp calls it and returns its value as the process exit
// code. Everything `run` captures must live as long as the App (capture
// shared_ptrs, not locals).
void SetRunCallback(CLI::App* sub, std::function<int()> run);

// Adds subcommand `name` whose flags bind to an `Options` constructed from
// it (kept alive by the callback) and whose run callback is `run(options)`.
template <typename Options>
CLI::App* AddCommand(CLI::App& app, const char* name, const char* help,
                     int (*run)(const Options&)) {
  CLI::App* sub = app.add_subcommand(name, help);
  auto options = std::make_shared<Options>(sub);
  SetRunCallback(sub, [options, run] { return run(*options); });
  return sub;
}

// Mirrors the global flags on `app` (once every subcommand is registered),
// parses argv and runs the selected subcommand. Returns the exit code: the
// subcommand's, 0 for --help/--version, kExitUsage (2) for any CLI11 parse
// error (unknown subcommand or flag, missing value, a global flag the
// subcommand does not take, ...) after CLI11 has printed its message, and
// kExitUsage with the help text on stderr when no subcommand was given.
int RunApp(CLI::App& app, int argc, const char* const* argv);

// Prints "error: <status message>" to `err` (std::cerr by default) and
// returns `exit_code`. For use as `return ReportError(status, kExitUsage);`.
int ReportError(const absl::Status& status, int exit_code);
int ReportError(const absl::Status& status, int exit_code, std::ostream& err);

// kExitUsage for InvalidArgument (the user's input was wrong), else
// kExitFailure.
int ExitCodeFor(const absl::Status& status);

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_COMMAND_H_
