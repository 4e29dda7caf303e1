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
// Exit codes: common/exit_codes.h (kExitOk 0, kExitFailure 1, kExitUsage 2).
#ifndef RPGPE_CLIENT_COMMAND_H_
#define RPGPE_CLIENT_COMMAND_H_

#include <CLI/CLI.hpp>
#include <functional>
#include <iosfwd>
#include <string>

#include "absl/status/status.h"
#include "common/exit_codes.h"

namespace rpgpe {

// Sets up the top-level App: --version, and at most one subcommand (RunApp
// fails with usage when none is given).
void ConfigureApp(CLI::App& app);

// Makes `run` the callback of subcommand `sub`: after a successful parse
// selecting `sub`, RunApp calls it and returns its value as the process exit
// code. Everything `run` captures must live as long as the App (capture
// shared_ptrs, not locals).
void SetRunCallback(CLI::App* sub, std::function<int()> run);

// Parses argv and runs the selected subcommand. Returns the exit code: the
// subcommand's, 0 for --help/--version, kExitUsage (2) for any CLI11 parse
// error (unknown subcommand or flag, missing value, ...) after CLI11 has
// printed its message, and kExitUsage with the help text on stderr when no
// subcommand was given.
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
