#include "client/command.h"

#include <iostream>
#include <utility>

#include "common/version.h"

namespace rpgpe {

void ConfigureApp(CLI::App& app) {
  app.set_version_flag("--version", std::string("rpgpe ") + VersionString());
  // At most one subcommand; RunApp reports a missing one, so that an unknown
  // word is reported as such ("The following argument was not expected").
  app.require_subcommand(0, 1);
}

void SetRunCallback(CLI::App* sub, std::function<int()> run) {
  sub->callback([run = std::move(run)]() {
    const int code = run();
    // CLI11's way to leave parse() with an exit code; RunApp returns it.
    if (code != kExitOk) throw CLI::RuntimeError(code);
  });
}

int RunApp(CLI::App& app, int argc, const char* const* argv) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::RuntimeError& e) {
    return e.get_exit_code();
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);  // prints help, version or the error
    return code == 0 ? kExitOk : kExitUsage;
  }
  if (app.get_subcommands().empty()) {
    std::cerr << "A subcommand is required\n" << app.help();
    return kExitUsage;
  }
  return kExitOk;
}

int ReportError(const absl::Status& status, int exit_code, std::ostream& err) {
  err << "error: " << status.message() << std::endl;
  return exit_code;
}

int ReportError(const absl::Status& status, int exit_code) {
  return ReportError(status, exit_code, std::cerr);
}

int ExitCodeFor(const absl::Status& status) {
  return status.code() == absl::StatusCode::kInvalidArgument ? kExitUsage : kExitFailure;
}

}  // namespace rpgpe
