// The conventions the three binaries share (docs/cli.md), tested on the real
// binaries: global flags before or after the subcommand, `rpgpe help`, the
// same --version everywhere (logged at start, announced by workers), exit
// code 2 for every usage error, an unreachable coordinator reported at once
// as "connection refused", and distinct default worker names on one host.
#include <arpa/inet.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "tests/support/history.h"
#include "tests/support/process.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::FreeLoopbackPort;
using ::rpgpe::testing::JsonLines;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::ReadFile;
using ::rpgpe::testing::RunCommand;
using ::testing::HasSubstr;
using ::testing::Not;
using ::testing::StartsWith;

CommandResult Rpgpe(std::vector<std::string> args) {
  args.insert(args.begin(), BinDir() + "/rpgpe");
  return RunCommand(args);
}

std::string NobodyAddress() { return "127.0.0.1:" + std::to_string(FreeLoopbackPort()); }

// "0.1.0" of "rpgpe 0.1.0\n" (the second word of a --version line).
std::string VersionOf(const std::string& version_line) {
  const size_t space = version_line.find(' ');
  const size_t end = version_line.find('\n');
  if (space == std::string::npos) return "";
  return version_line.substr(space + 1, end == std::string::npos ? end : end - space - 1);
}

std::string FirstLine(const std::string& text) { return text.substr(0, text.find('\n')); }

std::string Hostname() {
  char buffer[256] = {};
  gethostname(buffer, sizeof(buffer) - 1);
  return buffer;
}

class GlobalFlags : public ::testing::Test {
 protected:
  void SetUp() override {
    cluster_ = std::make_unique<Cluster>(MakeTempDir("rpgpe-cli-global"));
    address_ = cluster_->StartCoordinator();
    ASSERT_NE(address_, "") << cluster_->coordinator_log();
    // A job to list (it waits for a worker offering lq: none is started).
    const CommandResult submit = Rpgpe({"submit", "--coordinator", address_, "--env", "lq",
                                        "--iterations", "2", "--wait-for-env", "--name", "g"});
    ASSERT_EQ(submit.exit_code, 0) << submit.err;
    job_id_ = FirstLine(submit.out);
  }

  std::unique_ptr<Cluster> cluster_;
  std::string address_;
  std::string job_id_;
};

TEST_F(GlobalFlags, ConnectionFlagsAndOutputBeforeOrAfterTheSubcommandMeanTheSame) {
  const CommandResult before = Rpgpe({"--coordinator", address_, "--output", "json", "list"});
  const CommandResult after = Rpgpe({"list", "--coordinator", address_, "--output", "json"});
  const CommandResult mixed = Rpgpe({"--output", "json", "list", "--coordinator", address_});
  for (const CommandResult* r : {&before, &after, &mixed}) {
    ASSERT_EQ(r->exit_code, 0) << r->err;
    ASSERT_EQ(nlohmann::json::parse(r->out).at("items").size(), 1u) << r->out;  // the one job
    EXPECT_THAT(r->out, HasSubstr("\"" + job_id_ + "\""));
  }
  EXPECT_EQ(before.out, after.out);
  // Text by default, whichever side: the table's header.
  const CommandResult text = Rpgpe({"--coordinator", address_, "list"});
  ASSERT_EQ(text.exit_code, 0) << text.err;
  EXPECT_THAT(text.out, StartsWith("ID "));
  EXPECT_THAT(text.out, HasSubstr(job_id_));
  // With a positional argument after the subcommand.
  const CommandResult status = Rpgpe({"--coordinator", address_, "status", job_id_});
  ASSERT_EQ(status.exit_code, 0) << status.err;
  EXPECT_THAT(status.out, StartsWith("job " + job_id_));
}

TEST_F(GlobalFlags, TheFlagAfterTheSubcommandWins) {
  const std::string nobody = NobodyAddress();
  const CommandResult after_wins =
      Rpgpe({"--coordinator", nobody, "list", "--coordinator", address_});
  EXPECT_EQ(after_wins.exit_code, 0) << after_wins.err;
  EXPECT_THAT(after_wins.out, HasSubstr(job_id_));
  const CommandResult after_is_nobody =
      Rpgpe({"--coordinator", address_, "list", "--coordinator", nobody});
  EXPECT_EQ(after_is_nobody.exit_code, 1);
  EXPECT_THAT(after_is_nobody.err, HasSubstr("cannot reach coordinator at " + nobody));
}

TEST_F(GlobalFlags, TheSubcommandsChecksApplyToFlagsGivenBeforeIt) {
  // --timeout's range, TLS files and --output's values are checked as if
  // they had been given after the subcommand.
  const CommandResult timeout = Rpgpe({"--timeout", "0", "list", "--coordinator", address_});
  EXPECT_EQ(timeout.exit_code, 2);
  EXPECT_THAT(timeout.err, HasSubstr("--timeout"));
  const CommandResult ca =
      Rpgpe({"--tls-ca", cluster_->dir() + "/no-such-ca.pem", "list", "--coordinator", address_});
  EXPECT_EQ(ca.exit_code, 2);
  EXPECT_THAT(ca.err, HasSubstr("--tls-ca"));
  const CommandResult output = Rpgpe({"--output", "yaml", "list", "--coordinator", address_});
  EXPECT_EQ(output.exit_code, 2);
  EXPECT_THAT(output.err, HasSubstr("--output"));
  // experiment --local excludes --coordinator, given on either side.
  const CommandResult excluded =
      Rpgpe({"--coordinator", address_, "experiment", "lq", "--local", "--no-plot"});
  EXPECT_EQ(excluded.exit_code, 2);
  EXPECT_THAT(excluded.err, HasSubstr("--coordinator"));
}

TEST(GlobalFlagsLocal, OutputBeforeLocalAndFlagsASubcommandDoesNotTake) {
  const CommandResult json = Rpgpe({"--output", "json", "local", "--env", "lq", "--iterations", "2",
                                    "--samples", "4", "--seed", "1"});
  ASSERT_EQ(json.exit_code, 0) << json.err;
  const CommandResult same = Rpgpe({"local", "--env", "lq", "--iterations", "2", "--samples", "4",
                                    "--seed", "1", "--output", "json"});
  ASSERT_EQ(same.exit_code, 0) << same.err;
  // The same records (but their wall times).
  std::vector<nlohmann::json> before = JsonLines(json.out);
  std::vector<nlohmann::json> after = JsonLines(same.out);
  ASSERT_FALSE(before.empty()) << json.out;
  for (std::vector<nlohmann::json>* lines : {&before, &after}) {
    for (nlohmann::json& line : *lines) line.erase("seconds");
  }
  EXPECT_EQ(before, after);
  // `local` talks to no coordinator: a connection flag before it is an error.
  const CommandResult wrong =
      Rpgpe({"--coordinator", "127.0.0.1:1", "local", "--env", "lq", "--iterations", "1"});
  EXPECT_EQ(wrong.exit_code, 2);
  EXPECT_THAT(wrong.err, HasSubstr("--coordinator"));
  EXPECT_THAT(wrong.err, HasSubstr("local"));
  // No subcommand at all.
  const CommandResult none = Rpgpe({"--coordinator", "127.0.0.1:1"});
  EXPECT_EQ(none.exit_code, 2);
}

TEST(Help, HelpSubcommandAndFlagsExitZeroAndPointToEnvs) {
  const CommandResult help = Rpgpe({"help"});
  EXPECT_EQ(help.exit_code, 0) << help.err;
  EXPECT_THAT(help.out, HasSubstr("Global flags"));
  EXPECT_THAT(help.out, HasSubstr("--coordinator"));
  EXPECT_THAT(help.out, HasSubstr("--output"));
  EXPECT_THAT(help.out, HasSubstr("rpgpe envs --local"));
  const CommandResult dash_help = Rpgpe({"--help"});
  EXPECT_EQ(dash_help.exit_code, 0);
  EXPECT_EQ(dash_help.out, help.out);
  for (const std::string command : {"submit", "local"}) {
    SCOPED_TRACE(command);
    const CommandResult sub = Rpgpe({"help", command});
    EXPECT_EQ(sub.exit_code, 0) << sub.err;
    EXPECT_THAT(sub.out, HasSubstr("--env-param"));
    EXPECT_THAT(sub.out, HasSubstr("rpgpe envs NAME"));
    EXPECT_THAT(sub.out, HasSubstr("rpgpe envs --local"));
    EXPECT_EQ(Rpgpe({command, "--help"}).out, sub.out);
  }
  const CommandResult list = Rpgpe({"help", "list"});
  EXPECT_EQ(list.exit_code, 0);
  EXPECT_THAT(list.out, HasSubstr("--coordinator"));
  EXPECT_THAT(list.out, HasSubstr("HOST:PORT"));
  const CommandResult unknown = Rpgpe({"help", "nope"});
  EXPECT_EQ(unknown.exit_code, 2);
  EXPECT_THAT(unknown.err, HasSubstr("nope"));
}

TEST(Help, EveryCoordinatorCommandTakesTheSameConnectionFlags) {
  // Same names, value types and --timeout default everywhere (experiment
  // included: it once had --coordinator TEXT and a 60 s timeout).
  for (const std::string command : {"submit", "status", "watch", "cancel", "result", "history",
                                    "list", "workers", "envs", "experiment", "render"}) {
    SCOPED_TRACE(command);
    const CommandResult r = Rpgpe({command, "--help"});
    ASSERT_EQ(r.exit_code, 0);
    EXPECT_THAT(r.out, HasSubstr("--coordinator HOST:PORT"));
    EXPECT_THAT(r.out, HasSubstr("--timeout SECONDS"));
    EXPECT_THAT(r.out, HasSubstr("(default 10;"));
    EXPECT_THAT(r.out, HasSubstr("--auth-token-file FILE"));
    EXPECT_THAT(r.out, HasSubstr("--tls-ca FILE"));
  }
}

TEST(Version, AllThreeBinariesPrintTheSameVersion) {
  const CommandResult cli = Rpgpe({"--version"});
  const CommandResult coordinator = RunCommand({BinDir() + "/rpgpe-coordinator", "--version"});
  const CommandResult worker = RunCommand({BinDir() + "/rpgpe-worker", "--version"});
  EXPECT_EQ(cli.exit_code, 0);
  EXPECT_EQ(coordinator.exit_code, 0);
  EXPECT_EQ(worker.exit_code, 0);
  EXPECT_THAT(cli.out, StartsWith("rpgpe "));
  EXPECT_THAT(coordinator.out, StartsWith("rpgpe-coordinator "));
  EXPECT_THAT(worker.out, StartsWith("rpgpe-worker "));
  const std::string version = VersionOf(cli.out);
  EXPECT_THAT(version, ::testing::MatchesRegex("[0-9]+\\.[0-9]+\\.[0-9]+.*"));
  EXPECT_EQ(VersionOf(coordinator.out), version);
  EXPECT_EQ(VersionOf(worker.out), version);
}

TEST(ExitCodes, UsageErrorsExitTwoForAllThreeBinaries) {
  const std::vector<std::vector<std::string>> cases = {
      {"rpgpe", "--bogus"},
      {"rpgpe", "list", "--bogus"},
      {"rpgpe", "nope"},
      {"rpgpe", "list", "--timeout", "-1"},
      {"rpgpe-coordinator", "--bogus"},
      {"rpgpe-coordinator", "--max-attempts", "0"},
      {"rpgpe-coordinator", "--min-chunks", "0"},
      {"rpgpe-coordinator", "--chunk-cost-us", "-1"},
      {"rpgpe-coordinator", "--log-level", "loud"},
      {"rpgpe-coordinator", "--db"},
      {"rpgpe-worker", "--bogus"},
      {"rpgpe-worker", "--threads", "-1"},
      {"rpgpe-worker", "--coordinator", "no-port"},
  };
  for (std::vector<std::string> args : cases) {
    SCOPED_TRACE(::testing::PrintToString(args));
    args[0] = BinDir() + "/" + args[0];
    const CommandResult r = RunCommand(args);
    EXPECT_EQ(r.exit_code, 2) << r.err;
    EXPECT_NE(r.err, "");
  }
}

TEST(ConnectionRefused, IsReportedAtOnceNotAtTheDeadline) {
  const std::string nobody = NobodyAddress();
  // A 30 s deadline: had the call waited for it, the error would be
  // DEADLINE_EXCEEDED; a refused connection fails the call with UNAVAILABLE
  // at the first attempt.
  for (const std::vector<std::string>& args : std::vector<std::vector<std::string>>{
           {"status", "j-1", "--coordinator", nobody, "--timeout", "30"},
           {"--coordinator", nobody, "--timeout", "30", "list"},
           {"workers", "--coordinator", nobody, "--timeout", "30"},
           {"watch", "j-1", "--coordinator", nobody, "--reconnect-seconds", "0"}}) {
    SCOPED_TRACE(::testing::PrintToString(args));
    const CommandResult r = Rpgpe(args);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_THAT(r.err, HasSubstr("error: cannot reach coordinator at " + nobody +
                                 ": connection refused ("));
    EXPECT_THAT(r.err, HasSubstr("UNAVAILABLE"));
    EXPECT_THAT(r.err, Not(HasSubstr("DEADLINE_EXCEEDED")));
  }
}

TEST(Workers, DefaultNamesAreDistinctAndWorkersAnnounceTheirVersion) {
  Cluster cluster(MakeTempDir("rpgpe-cli-workers"));
  const std::string address = cluster.StartCoordinator();
  ASSERT_NE(address, "") << cluster.coordinator_log();
  std::vector<std::unique_ptr<ChildProcess>> workers;
  for (int i = 0; i < 2; ++i) {
    workers.push_back(ChildProcess::Start(
        {BinDir() + "/rpgpe-worker", "--coordinator", address, "--threads", "1"},
        cluster.dir() + "/worker." + std::to_string(i) + ".log"));
  }
  ASSERT_TRUE(cluster.WaitForWorkers(2, 30000));
  const std::string version = VersionOf(Rpgpe({"--version"}).out);

  const CommandResult json = Rpgpe({"workers", "--coordinator", address, "--output", "json"});
  ASSERT_EQ(json.exit_code, 0) << json.err;
  const nlohmann::json listed = nlohmann::json::parse(json.out).at("items");  // {"items": [...]}
  ASSERT_EQ(listed.size(), 2u) << json.out;
  std::set<std::string> names;
  for (const nlohmann::json& w : listed) {
    names.insert(w.value("name", ""));
    EXPECT_EQ(w.value("version", ""), version) << w.dump();
  }
  const std::set<std::string> expected = {Hostname() + "-" + std::to_string(workers[0]->pid()),
                                          Hostname() + "-" + std::to_string(workers[1]->pid())};
  EXPECT_EQ(names, expected);

  const CommandResult text = Rpgpe({"--coordinator", address, "workers"});
  ASSERT_EQ(text.exit_code, 0) << text.err;
  EXPECT_THAT(FirstLine(text.out), HasSubstr("VERSION"));
  for (const std::string& name : expected) {
    EXPECT_THAT(text.out, HasSubstr(version + " "));
    EXPECT_THAT(text.out, HasSubstr(name));
  }

  // The daemons' first log line names them and their version.
  EXPECT_THAT(FirstLine(cluster.coordinator_log()),
              HasSubstr("rpgpe-coordinator " + version + " starting"));
  for (int i = 0; i < 2; ++i) {
    EXPECT_THAT(FirstLine(ReadFile(cluster.dir() + "/worker." + std::to_string(i) + ".log")),
                HasSubstr("rpgpe-worker " + version + " starting"));
  }
}

}  // namespace
}  // namespace rpgpe
