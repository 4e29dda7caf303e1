// End-to-end tests of the `rpgpe` binary's local and evaluate commands
// (${RPGPE_BUILD_DIR}/bin/rpgpe), plus the JSON record format they print.
#include <fcntl.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "client/output/output.h"
#include "proto/convert.h"

extern char** environ;

namespace rpgpe {
namespace {

using ::testing::HasSubstr;
using ::testing::Not;
using ::testing::StartsWith;

struct RunResult {
  int exit_code = -1;
  std::string out;
  std::string err;
};

std::string ReadFile(const std::string& path) {
  std::ifstream in(path);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

// ${RPGPE_BUILD_DIR}/bin/rpgpe (set by ctest); when run by hand, the
// binary next to this test's directory (build/tests/.. /bin/rpgpe).
std::string BinaryPath() {
  if (const char* dir = std::getenv("RPGPE_BUILD_DIR"); dir != nullptr) {
    return std::string(dir) + "/bin/rpgpe";
  }
  char self[4096] = {};
  const ssize_t n = readlink("/proc/self/exe", self, sizeof(self) - 1);
  std::string path(self, n > 0 ? n : 0);
  return path.substr(0, path.rfind('/')) + "/../bin/rpgpe";
}

// Runs the rpgpe binary with `args`; stdout and stderr go to temp files.
RunResult Rpgpe(const std::vector<std::string>& args) {
  static int counter = 0;
  const std::string base = testing::TempDir() + "/rpgpe_cli_" + std::to_string(getpid()) + "_" +
                           std::to_string(counter++);
  const std::string out_path = base + ".out", err_path = base + ".err";
  const std::string binary = BinaryPath();
  std::vector<char*> argv;
  argv.push_back(const_cast<char*>(binary.c_str()));
  for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
  argv.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, 1, out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC,
                                   0644);
  posix_spawn_file_actions_addopen(&actions, 2, err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC,
                                   0644);
  RunResult result;
  pid_t pid = 0;
  const int rc = posix_spawn(&pid, binary.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) {
    ADD_FAILURE() << "cannot run " << binary << ": " << rc;
    return result;
  }
  int status = 0;
  waitpid(pid, &status, 0);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  result.out = ReadFile(out_path);
  result.err = ReadFile(err_path);
  std::remove(out_path.c_str());
  std::remove(err_path.c_str());
  return result;
}

const std::vector<std::string> kLocalJson = {
    "local", "--env", "lq", "--method", "r-pgpe-ob", "--iterations", "5", "--output", "json"};

std::vector<std::string> With(std::vector<std::string> args, const std::vector<std::string>& more) {
  args.insert(args.end(), more.begin(), more.end());
  return args;
}

TEST(CliLocalTest, JsonPrintsIterationsThenResult) {
  const RunResult r = Rpgpe(kLocalJson);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> lines = Lines(r.out);
  ASSERT_EQ(lines.size(), 6u) << r.out;
  for (int k = 0; k < 5; ++k) {
    const nlohmann::json j = nlohmann::json::parse(lines[k]);
    EXPECT_EQ(j.at("type"), "iteration");
    EXPECT_EQ(j.at("iteration"), k);
    EXPECT_TRUE(j.at("iteration").is_number_integer());
    for (const char* key :
         {"mean_return", "lambda", "baseline", "direction_norm", "grad_j_norm", "v_hat",
          "total_steps", "eta", "tau", "eta_next", "tau_next", "seconds", "test_return"}) {
      EXPECT_TRUE(j.contains(key)) << key << " in " << lines[k];
    }
    EXPECT_EQ(j.size(), 15u) << lines[k];
    EXPECT_TRUE(j.at("test_return").is_null());  // no test iteration: null, every key present
    EXPECT_EQ(j.at("eta").size(), 1u);           // lq: d = 1
    EXPECT_EQ(j.at("total_steps"), 100);         // N = 10 episodes of T = 10
  }
  const nlohmann::json last = nlohmann::json::parse(lines[5]);
  EXPECT_EQ(last.at("type"), "result");
  EXPECT_EQ(last.size(), 6u) << lines[5];
  EXPECT_TRUE(last.at("test_return").is_number());
  // The best test: only the final one here (no test interval).
  EXPECT_EQ(last.at("best").at("iteration"), last.at("iterations"));
  EXPECT_EQ(last.at("best").at("test_return"), last.at("test_return"));
  EXPECT_EQ(last.at("best").at("eta"), last.at("eta"));
  EXPECT_EQ(last.at("eta").size(), 1u);
  EXPECT_EQ(last.at("tau").size(), 1u);
  EXPECT_EQ(last.at("iterations"), 5);
  // The final distribution is the last step's result.
  EXPECT_EQ(last.at("eta"), nlohmann::json::parse(lines[4]).at("eta_next"));
}

TEST(CliLocalTest, TestIntervalAddsTestReturn) {
  const RunResult r = Rpgpe(With(kLocalJson, {"--test-interval", "2", "--test-episodes", "10"}));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> lines = Lines(r.out);
  ASSERT_EQ(lines.size(), 6u);
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(nlohmann::json::parse(lines[k]).at("test_return").is_number(), k % 2 == 0) << k;
  }
}

// Drops the timing field from every line.
std::vector<std::string> WithoutTiming(const std::string& out) {
  std::vector<std::string> lines;
  for (const std::string& line : Lines(out)) {
    nlohmann::json j = nlohmann::json::parse(line);
    j.erase("seconds");
    lines.push_back(j.dump());
  }
  return lines;
}

TEST(CliLocalTest, OutputDoesNotDependOnThreads) {
  const RunResult one = Rpgpe(With(kLocalJson, {"--threads", "1"}));
  const RunResult two = Rpgpe(With(kLocalJson, {"--threads", "2"}));
  const RunResult many = Rpgpe(With(kLocalJson, {"--threads", "7", "--samples", "13"}));
  ASSERT_EQ(one.exit_code, 0) << one.err;
  ASSERT_EQ(two.exit_code, 0) << two.err;
  ASSERT_EQ(many.exit_code, 0) << many.err;
  EXPECT_EQ(WithoutTiming(one.out), WithoutTiming(two.out));
  EXPECT_EQ(WithoutTiming(one.out).size(), 6u);
  EXPECT_EQ(WithoutTiming(Rpgpe(With(kLocalJson, {"--threads", "1", "--samples", "13"})).out),
            WithoutTiming(many.out));
}

TEST(CliLocalTest, TraceWritesSamplesPerIteration) {
  const std::string trace = testing::TempDir() + "/rpgpe_trace_" + std::to_string(getpid());
  const RunResult r = Rpgpe(With(kLocalJson, {"--trace", trace, "--samples", "6"}));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> out = Lines(r.out);
  const std::vector<std::string> lines = Lines(ReadFile(trace));
  ASSERT_EQ(lines.size(), 5u);
  for (int k = 0; k < 5; ++k) {
    const nlohmann::json t = nlohmann::json::parse(lines[k]);
    const nlohmann::json record = nlohmann::json::parse(out[k]);
    EXPECT_EQ(t.at("iteration"), k);
    ASSERT_EQ(t.at("thetas").size(), 6u);  // N x d
    for (const nlohmann::json& theta : t.at("thetas")) EXPECT_EQ(theta.size(), 1u);
    ASSERT_EQ(t.at("returns").size(), 6u);
    EXPECT_EQ(t.at("direction").size(), 2u);  // 2d
    for (const char* key :
         {"eta", "tau", "eta_next", "tau_next", "lambda", "baseline", "mean_return"}) {
      EXPECT_EQ(t.at(key), record.at(key)) << key;
    }
    double sum = 0.0;
    for (const nlohmann::json& ret : t.at("returns")) sum += ret.get<double>();
    EXPECT_NEAR(sum / 6, t.at("mean_return").get<double>(), 1e-12);
  }
  std::remove(trace.c_str());
}

TEST(CliLocalTest, TextOutput) {
  const RunResult r = Rpgpe({"local", "--env", "lq", "--iterations", "3", "--test-interval", "2"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> lines = Lines(r.out);
  ASSERT_EQ(lines.size(), 7u) << r.out;
  EXPECT_THAT(lines[0], StartsWith("iter   0  mean "));
  EXPECT_THAT(lines[0], HasSubstr("  lambda 1.0e-06  baseline "));
  EXPECT_THAT(lines[0], HasSubstr("  |d| "));
  EXPECT_THAT(lines[0], HasSubstr("  test "));
  EXPECT_THAT(lines[1], Not(HasSubstr("test")));
  EXPECT_THAT(lines[3], StartsWith("test return over 100 episodes: "));
  EXPECT_THAT(lines[4], StartsWith("eta = ["));
  EXPECT_THAT(lines[5], StartsWith("tau = ["));
  EXPECT_THAT(lines[6], StartsWith("best: test return "));  // of the tests at 0, 2 and 3
}

TEST(CliLocalTest, SpecFileWithOverride) {
  const std::string spec = testing::TempDir() + "/rpgpe_spec_" + std::to_string(getpid());
  std::ofstream(spec) << R"({"env": {"name": "lq"}, "iterations": 9, "samples": 4})";
  const RunResult r = Rpgpe({"local", "--spec", spec, "--iterations", "2", "--output", "json"});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> lines = Lines(r.out);
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(nlohmann::json::parse(lines[0]).at("total_steps"), 40);  // N = 4 from the file
  std::remove(spec.c_str());
}

struct BadInput {
  std::vector<std::string> args;
  std::string message;  // expected in stderr
};

TEST(CliLocalTest, BadInputExitsTwoNamingTheField) {
  const std::vector<std::string> local = {"local", "--iterations", "1"};
  const std::vector<BadInput> cases = {
      {With(local, {"--env", "nope"}), "env.name"},
      {With(local, {"--env", "lq", "--method", "nope"}), "method: unknown 'nope'"},
      {With(local, {"--env", "lq", "--samples", "0"}), "samples: must be in [1, "},
      {With(local, {"--env", "lq", "--horizon", "0"}), "horizon: must be in [1, "},
      {With(local, {"--env", "lq", "--discount", "1.5"}), "discount: must be in (0, 1], got 1.5"},
      {With(local, {"--env", "lq", "--discount", "0"}), "discount: must be in (0, 1], got 0"},
      {With(local, {"--env", "lq", "--initial-tau", "0"}), "initial_tau: must be"},
      {With(local, {"--env", "lq", "--discount", "nan"}),
       "--discount: must be a finite number, got 'nan'"},
      {With(local, {"--env", "lq", "--samples", "abc"}), "--samples: must be an integer"},
      {With(local, {"--env", "lq", "--threads", "-1"}), "--threads: must be >= 0"},
      {With(local, {"--env", "lq", "--output", "xml"}),
       "--output: must be one of text, json; got 'xml'"},
      {With(local, {"--env", "lq", "--trace", "/nonexistent-dir/trace"}), "--trace: cannot open"},
      {With(local, {}), "env.name: required"},
      {{"evaluate", "--env", "mountain-car", "--theta", "1,2,3"},
       "theta: must have d = 12 entries for mountain-car's policy, got 3"},
      {{"evaluate", "--env", "lq", "--theta", "1,x"}, "--theta[1]: must be a finite number"},
      {{"evaluate", "--env", "lq"}, "theta: required"},
      {{"evaluate", "--env", "lq", "--theta", "1", "--episodes", "0"}, "episodes: must be in"},
      {{"evaluate", "--env", "lq", "--theta", "1", "--discount", "2"}, "discount: must be in"},
  };
  for (const BadInput& c : cases) {
    SCOPED_TRACE(testing::PrintToString(c.args));
    const RunResult r = Rpgpe(c.args);
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_THAT(r.err, StartsWith("error: "));
    EXPECT_THAT(r.err, HasSubstr(c.message));
    EXPECT_EQ(r.out, "");
  }
}

TEST(CliLocalTest, FailedTrainingExitsOne) {
  // lq's state overflows with theta = 1e300: the job fails, the input was valid.
  const RunResult r =
      Rpgpe({"local", "--env", "lq", "--initial-eta", "1e300", "--iterations", "2"});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_THAT(r.err, StartsWith("error: "));
  const RunResult e = Rpgpe({"evaluate", "--env", "lq", "--theta", "1e300"});
  EXPECT_EQ(e.exit_code, 1);
  EXPECT_THAT(e.err, StartsWith("error: "));
}

TEST(CliLocalTest, UsageErrorsExitTwo) {
  for (const std::vector<std::string>& args :
       std::vector<std::vector<std::string>>{{},
                                             {"nope"},
                                             {"local", "--bogus"},
                                             {"local", "--env"},
                                             {"evaluate", "--samples", "3"}}) {
    SCOPED_TRACE(testing::PrintToString(args));
    const RunResult r = Rpgpe(args);
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.err, "");
  }
  const RunResult help = Rpgpe({"local", "--help"});
  EXPECT_EQ(help.exit_code, 0);
  EXPECT_THAT(help.out, HasSubstr("--env-param"));
  const RunResult version = Rpgpe({"--version"});
  EXPECT_EQ(version.exit_code, 0);
  EXPECT_THAT(version.out, StartsWith("rpgpe "));
}

TEST(CliEvaluateTest, PrintsTheMeanReturn) {
  const std::vector<std::string> args = {"evaluate", "--env", "lq",     "--theta", "-0.5",
                                         "--output", "json",  "--seed", "3"};
  const RunResult r = Rpgpe(args);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j.at("episodes"), 100);
  const double mean = j.at("mean_return").get<double>();
  EXPECT_TRUE(std::isfinite(mean));
  // lq's reward is in (1, 2]: the return of T = 10 steps with gamma = 0.99.
  EXPECT_GT(mean, 9.0);
  EXPECT_LT(mean, 20.0);
  EXPECT_EQ(Rpgpe(args).out, r.out);  // deterministic
  EXPECT_NE(Rpgpe(With(args, {"--seed", "4"})).out, r.out);

  const RunResult text = Rpgpe({"evaluate", "--env", "mountain-car", "--theta",
                                "0,0,0,0,0,0,0,0,0,0,0,0", "--episodes", "3"});
  ASSERT_EQ(text.exit_code, 0) << text.err;
  EXPECT_THAT(text.out, StartsWith("mean return over 3 episodes: "));
}

IterationRecord SampleRecord() {
  IterationRecord r;
  r.iteration = 3;
  r.before.eta = Eigen::VectorXd::Constant(2, 0.1 + 0.2);
  r.before.tau = Eigen::VectorXd::Constant(2, 1.0 / 3.0);
  r.after.eta = Eigen::VectorXd::Constant(2, -1e-300);
  r.after.tau = Eigen::VectorXd::Constant(2, 2.0);
  r.returns = Eigen::VectorXd::Constant(4, 1.5);
  r.total_steps = 40;
  r.mean_return = -12.345678901234567;
  r.lambda = 1e-5;
  r.baseline = -11.2;
  r.v_hat = 7.0;
  r.grad_j_norm = 3.0;
  r.direction_norm = 3.21;
  r.direction = Eigen::VectorXd::Zero(4);
  r.seconds = 0.5;
  return r;
}

TEST(OutputTest, RecordToJsonKeysAndRoundTrip) {
  IterationRecord r = SampleRecord();
  const nlohmann::json timed = RecordToJson(r, /*include_timing=*/true);
  EXPECT_EQ(timed.at("seconds"), 0.5);
  const nlohmann::json j = RecordToJson(r, /*include_timing=*/false);
  EXPECT_FALSE(j.contains("seconds"));
  EXPECT_TRUE(j.at("test_return").is_null());
  EXPECT_EQ(j.at("type"), "iteration");
  EXPECT_EQ(j.size(), 14u);
  // Shortest round-trip doubles: parsing the dump gives the same values.
  const nlohmann::json back = nlohmann::json::parse(j.dump());
  EXPECT_EQ(back.at("mean_return").get<double>(), r.mean_return);
  EXPECT_EQ(back.at("eta")[0].get<double>(), 0.1 + 0.2);
  EXPECT_EQ(back.at("tau")[1].get<double>(), 1.0 / 3.0);
  EXPECT_EQ(back.at("eta_next")[0].get<double>(), -1e-300);
  EXPECT_EQ(back.at("total_steps"), 40);

  EXPECT_FALSE(j.contains("obs_mean"));  // no normalizer: no keys
  EXPECT_FALSE(j.contains("obs_std"));
  r.obs_mean = Eigen::VectorXd::Constant(2, 0.25);
  r.obs_std = Eigen::VectorXd::Constant(2, 1.5);
  const nlohmann::json normalized = RecordToJson(r, false);
  EXPECT_EQ(normalized.size(), 16u);
  EXPECT_EQ(normalized.at("obs_mean"), nlohmann::json::array({0.25, 0.25}));
  EXPECT_EQ(normalized.at("obs_std"), nlohmann::json::array({1.5, 1.5}));

  r.test_return = -10.5;
  EXPECT_EQ(RecordToJson(r, false).at("test_return"), -10.5);
  EXPECT_EQ(FormatIterationText(r),
            "iter   3  mean -12.346  lambda 1.0e-05  baseline -11.2  |d| 3.21  test -10.500");
}

}  // namespace
TEST(OutputTest, ZeroTestEpisodesGiveANullTestReturn) {
  const RunResult r = Rpgpe(With(kLocalJson, {"--test-episodes", "0"}));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::vector<std::string> lines = Lines(r.out);
  ASSERT_EQ(lines.size(), 6u);
  EXPECT_TRUE(nlohmann::json::parse(lines[5]).at("test_return").is_null()) << lines[5];
}

TEST(OutputTest, ParseOutputFormatNamesTheAcceptedFormats) {
  EXPECT_EQ(*ParseOutputFormat("--output", "csv", {OutputFormat::kText, OutputFormat::kCsv}),
            OutputFormat::kCsv);
  absl::StatusOr<OutputFormat> bad = ParseOutputFormat("--output", "csv");
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(bad.status().message(), "--output: must be one of text, json; got 'csv'");
  const RunResult r = Rpgpe({"local", "--env", "lq", "--iterations", "1", "--output", "csv"});
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_THAT(r.err, HasSubstr("--output: must be one of text, json; got 'csv'"));
}

TEST(OutputTest, CsvQuotesPerRfc4180) {
  EXPECT_EQ(CsvField("plain"), "plain");
  EXPECT_EQ(CsvField("a,b"), "\"a,b\"");
  EXPECT_EQ(CsvField("say \"hi\""), "\"say \"\"hi\"\"\"");
  EXPECT_EQ(CsvField("two\nlines"), "\"two\nlines\"");
  EXPECT_EQ(CsvDouble(std::nullopt), "");
  EXPECT_EQ(CsvDouble(0.1 + 0.2), "0.30000000000000004");
  JobSummary s;
  s.id = "j-1";
  s.name = "a, \"b\"";
  s.state = JobState::kPending;
  s.iterations = 50;
  s.env = "lq";
  s.method = "pgpe";
  EXPECT_EQ(JobSummaryToCsv(s), "j-1,\"a, \"\"b\"\"\",pending,0,50,lq,pgpe,,,,,");
  const nlohmann::json j = JobSummaryToJson(s);
  EXPECT_TRUE(j.at("mean_return").is_null());
  EXPECT_TRUE(j.at("test_return").is_null());
  EXPECT_EQ(j.at("state"), "pending");
  EXPECT_TRUE(j.at("best_test_return").is_null());
  EXPECT_TRUE(j.at("best_iteration").is_null());
  EXPECT_EQ(j.size(), 12u);
  s.best_test_return = 2.5;
  s.best_iteration = 40;
  EXPECT_EQ(JobSummaryToCsv(s), "j-1,\"a, \"\"b\"\"\",pending,0,50,lq,pgpe,,,,2.5,40");
}

TEST(OutputTest, RecordToCsvHasTheJsonScalarsAndTauSummary) {
  IterationRecord r = SampleRecord();
  const std::string row = RecordToCsv(r);
  const std::string header = HistoryCsvHeader();
  EXPECT_EQ(std::count(row.begin(), row.end(), ','), std::count(header.begin(), header.end(), ','));
  EXPECT_EQ(row,
            "3,-12.345678901234567,1e-05,-11.2,3.21,3.0,7.0,40,,0.5,2,"
            "0.3333333333333333,0.3333333333333333,0.3333333333333333");
  r.before.tau.resize(0);  // not recorded
  r.test_return = -10.5;
  EXPECT_EQ(RecordToCsv(r), "3,-12.345678901234567,1e-05,-11.2,3.21,3.0,7.0,40,-10.5,0.5,,,,");
}

TEST(OutputTest, MessageToJsonKeepsEveryFieldAndIntegers) {
  JobSpec spec;
  spec.problem.seed = uint64_t{1} << 60;
  const nlohmann::json j = MessageToJson(JobSpecToProto(spec, "label"));
  EXPECT_EQ(j.at("seed").get<uint64_t>(), uint64_t{1} << 60);
  EXPECT_TRUE(j.at("seed").is_number_unsigned());
  EXPECT_EQ(j.at("name"), "label");
  EXPECT_TRUE(j.at("environment").is_null());  // unbound
  EXPECT_TRUE(j.at("initial_eta").is_array());
  EXPECT_TRUE(j.at("env").at("params").is_object());
  EnvironmentInfo info;
  info.name = "x";
  EnvParam unbounded;  // both bounds infinite
  unbounded.name = "p";
  unbounded.default_value = 1.0;
  info.params.push_back(unbounded);
  info.defaults.default_rbf_centers = {{1.0, 2.0}};
  const nlohmann::json e = MessageToJson(EnvironmentInfoToProto(info));
  EXPECT_TRUE(e.at("params")[0].at("min").is_null());
  EXPECT_TRUE(e.at("params")[0].at("max").is_null());
  EXPECT_EQ(e.at("default_rbf_centers"), nlohmann::json::parse("[[1.0, 2.0]]"));
}

}  // namespace rpgpe
