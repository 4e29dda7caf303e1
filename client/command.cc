#include "client/command.h"

#include <iostream>
#include <memory>
#include <set>
#include <utility>
#include <vector>

#include "common/version.h"

namespace rpgpe {
namespace {

constexpr char kGlobalGroup[] = "Global flags (before or after the subcommand)";

bool IsGlobal(const CLI::Option* option) { return option->get_group() == kGlobalGroup; }

std::vector<CLI::App*> NamedSubcommands(CLI::App& app) {
  return app.get_subcommands([](CLI::App* sub) { return !sub->get_name().empty(); });
}

// Before `sub` parses its own words: the global flags given before it
// become its own (as if given first after it). Throws a CLI11 usage error
// naming the flag when `sub` does not take one.
void HandOverGlobalFlags(CLI::App& app, CLI::App& sub) {
  for (CLI::Option* given :
       app.get_options([](CLI::Option* o) { return IsGlobal(o) && o->count() > 0; })) {
    CLI::Option* own = sub.get_option_no_throw(given->get_name());
    if (own == nullptr || !IsGlobal(own)) {
      throw CLI::ValidationError(given->get_name(), "given before `" + sub.get_name() +
                                                        "`, which does not take it (`rpgpe " +
                                                        sub.get_name() + " --help`)");
    }
    own->add_result(given->results());
  }
}

// Adds to `app` each global flag of its subcommands (once per name), and
// makes every subcommand take over those given before it.
void MirrorGlobalFlags(CLI::App& app) {
  std::set<std::string> mirrored;
  for (CLI::App* sub : NamedSubcommands(app)) {
    for (CLI::Option* option : sub->get_options([](CLI::Option* o) { return IsGlobal(o); })) {
      const std::string name = option->get_name();
      if (!mirrored.insert(name).second || app.get_option_no_throw(name) != nullptr) continue;
      const std::string description = option->get_description();
      CLI::Option* mirror = option->get_type_size_max() == 0
                                ? app.add_flag(name, description)
                                : app.add_option(name, CLI::callback_t(), description);
      mirror->type_name(option->get_type_name());
      MarkGlobalFlag(mirror);
    }
    sub->preparse_callback([&app, sub](std::size_t) { HandOverGlobalFlags(app, *sub); });
  }
}

}  // namespace

void ConfigureApp(CLI::App& app) {
  app.set_version_flag("--version", std::string("rpgpe ") + VersionString());
  // At most one subcommand; RunApp reports a missing one, so that an unknown
  // word is reported as such ("The following argument was not expected").
  app.require_subcommand(0, 1);
  app.footer(
      "`rpgpe help COMMAND` (or `rpgpe COMMAND --help`) prints a command's flags.\n"
      "Environments and their --env-param parameters: `rpgpe envs [NAME]` (what the "
      "coordinator's workers offer) or `rpgpe envs --local [NAME]` (this build's).\n"
      "Exit codes: 0 success, 1 failure (a job failed or was cancelled, the coordinator is "
      "unreachable), 2 bad input (docs/cli.md).");
  CLI::App* help =
      app.add_subcommand("help", "Print this help, or a command's: rpgpe help COMMAND");
  auto topic = std::make_shared<std::string>();
  help->add_option("command", *topic, "the command whose flags to print");
  SetRunCallback(help, [&app, topic]() {
    if (topic->empty()) {
      // Not app.help(): it would print the help of the selected subcommand
      // (this one).
      std::cout << app.get_formatter()->make_help(&app, app.get_name(), CLI::AppFormatMode::Normal);
      return kExitOk;
    }
    std::string names;
    for (CLI::App* sub : NamedSubcommands(app)) {
      if (sub->get_name() == *topic) {
        std::cout << sub->help(app.get_name());  // as `rpgpe COMMAND --help` prints it
        return kExitOk;
      }
      names += (names.empty() ? "" : ", ") + sub->get_name();
    }
    return ReportError(
        absl::InvalidArgumentError("help: no command '" + *topic + "'; the commands: " + names),
        kExitUsage);
  });
}

void MarkGlobalFlag(CLI::Option* option) {
  option->group(kGlobalGroup)->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
}

void SetRunCallback(CLI::App* sub, std::function<int()> run) {
  sub->callback([run = std::move(run)]() {
    const int code = run();
    // CLI11's way to leave parse() with an exit code; RunApp returns it.
    if (code != kExitOk) throw CLI::RuntimeError(code);
  });
}

int RunApp(CLI::App& app, int argc, const char* const* argv) {
  MirrorGlobalFlags(app);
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
