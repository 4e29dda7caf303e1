// End to end (issue 32): `rpgpe export` and `rpgpe evaluate --policy-file`
// against the real coordinator and a C++ worker loading plugins, on loopback.
//
// The properties: a field-preset job on the mountain-car-continuous plugin
// (normalized states, an RBF grid over them, actions clipped to [-1, 1])
// exports its final, best and recorded iterations; `evaluate --policy-file
// F --test` gives each one's test return to the last bit, on this process's
// own load of the plugin; the --iteration export is what the history
// recorded; the discrete cart-pole plugin's export does the same; status
// shows the policy, actions and normalizer; impossible exports fail naming
// what is missing, with the CLI's exit codes.
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::History;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::PluginPath;
using ::rpgpe::testing::ReadFile;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;

// `rpgpe evaluate --policy-file FILE --test --plugin PLUGIN --output json`:
// its mean return.
double TestAgain(const std::string& file, const std::string& plugin) {
  CommandResult r = RunCommand({testing::BinDir() + "/rpgpe", "evaluate", "--policy-file", file,
                                "--test", "--plugin", plugin, "--output", "json"});
  EXPECT_EQ(r.exit_code, 0) << r.err;
  return nlohmann::json::parse(r.out).at("mean_return").get<double>();
}

TEST(PolicyExportE2e, ExportsRunTheJobsTestsAgainToTheLastBit) {
  const std::string dir = MakeTempDir("rpgpe-export");
  const std::string mcc = PluginPath("mountain_car_continuous");
  const std::string cartpole = PluginPath("cartpole_discrete");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(2, {"--plugin", mcc, "--plugin", cartpole});
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());

  const std::string id =
      Submit(cluster.address(), {"--env", "mountain-car-continuous", "--preset", "field",
                                 "--samples", "10", "--iterations", "9", "--horizon", "150",
                                 "--test-episodes", "5", "--test-interval", "3", "--seed", "4"});
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();

  // The status: the policy written out, the declared actions, the normalizer.
  CommandResult status = cluster.Cli({"status", id});
  EXPECT_THAT(status.out, HasSubstr("policy linear, features rbf (7 x 7 centres, widths 1,1), "
                                    "bias true, d = 50"));
  EXPECT_THAT(status.out, HasSubstr("actions clipped to [-1, 1]"));
  EXPECT_THAT(status.out, HasSubstr("observation normalization running: mean ["));

  const std::string final_file = dir + "/final.json";
  CommandResult exported = cluster.Cli({"export", id, "--out", final_file});
  ASSERT_EQ(exported.exit_code, 0) << exported.err;
  EXPECT_THAT(exported.out, HasSubstr("(final, iteration 9"));
  EXPECT_EQ(TestAgain(final_file, mcc), job.result().test_return());

  const std::vector<v1::IterationRecord> history = History(stub.get(), id);
  ASSERT_EQ(history.size(), 9u);
  for (int k : {0, 3, 6}) {
    SCOPED_TRACE(k);
    const std::string file = absl::StrCat(dir, "/it", k, ".json");
    ASSERT_EQ(cluster.Cli({"export", id, "--iteration", absl::StrCat(k), "--out", file}).exit_code,
              0);
    const nlohmann::json doc = nlohmann::json::parse(ReadFile(file));
    ASSERT_EQ(doc.at("eta").size(), static_cast<size_t>(history[k].eta_size()));
    for (int i = 0; i < history[k].eta_size(); ++i) {
      EXPECT_EQ(doc.at("eta")[i].get<double>(), history[k].eta(i));
    }
    for (int i = 0; i < history[k].obs_std_size(); ++i) {
      EXPECT_EQ(doc.at("obs_std")[i].get<double>(), history[k].obs_std(i));
    }
    ASSERT_TRUE(history[k].has_test_return());
    EXPECT_EQ(TestAgain(file, mcc), history[k].test_return());
  }
  const std::string best_file = dir + "/best.json";
  ASSERT_EQ(cluster.Cli({"export", id, "--best", "--out", best_file}).exit_code, 0);
  EXPECT_EQ(TestAgain(best_file, mcc), job.best().test_return());

  // The deterministic policy eta on the test streams: a figure of the file
  // alone, the same from every process.
  CommandResult mean1 = RunCommand({testing::BinDir() + "/rpgpe", "evaluate", "--policy-file",
                                    final_file, "--plugin", mcc, "--episodes", "3"});
  CommandResult mean2 = RunCommand({testing::BinDir() + "/rpgpe", "evaluate", "--policy-file",
                                    final_file, "--plugin", mcc, "--episodes", "3"});
  ASSERT_EQ(mean1.exit_code, 0) << mean1.err;
  EXPECT_EQ(mean1.out, mean2.out);

  // Discrete actions: the argmax of 2 outputs.
  const std::string discrete =
      Submit(cluster.address(),
             {"--env", "cartpole-discrete", "--samples", "10", "--iterations", "4", "--seed", "7",
              "--horizon", "100", "--test-episodes", "4", "--method", "pgpe-ob", "--bias", "true"});
  const v1::Job discrete_job = WaitForState(stub.get(), discrete, IsFinal, 120000);
  ASSERT_EQ(discrete_job.state(), v1::JOB_STATE_SUCCEEDED) << discrete_job.error();
  EXPECT_THAT(cluster.Cli({"status", discrete}).out,
              HasSubstr("actions Discrete(2): the index of the largest of 2 outputs"));
  const std::string discrete_file = dir + "/discrete.json";
  ASSERT_EQ(cluster.Cli({"export", discrete, "--out", discrete_file}).exit_code, 0);
  EXPECT_EQ(TestAgain(discrete_file, cartpole), discrete_job.result().test_return());

  // Impossible exports: what is missing, exit code 1 (2 for a bad flag).
  const std::string untested =
      Submit(cluster.address(), {"--env", "cartpole-discrete", "--samples", "4", "--iterations",
                                 "2", "--test-episodes", "0", "--record-vectors", "none"});
  ASSERT_EQ(WaitForState(stub.get(), untested, IsFinal, 120000).state(), v1::JOB_STATE_SUCCEEDED);
  CommandResult no_best = cluster.Cli({"export", untested, "--best", "--out", dir + "/x.json"});
  EXPECT_EQ(no_best.exit_code, 1);
  EXPECT_THAT(no_best.err, HasSubstr("test_episodes 0"));
  CommandResult unrecorded =
      cluster.Cli({"export", untested, "--iteration", "1", "--out", dir + "/x.json"});
  EXPECT_EQ(unrecorded.exit_code, 1);
  EXPECT_THAT(unrecorded.err, HasSubstr("without its vectors (record_vectors none)"));
  CommandResult out_of_range =
      cluster.Cli({"export", untested, "--iteration", "7", "--out", dir + "/x.json"});
  EXPECT_EQ(out_of_range.exit_code, 2);
  EXPECT_THAT(out_of_range.err, HasSubstr("iteration: must be in [0, 2]"));
  // The plugin's environment is not built in.
  CommandResult no_plugin = RunCommand(
      {testing::BinDir() + "/rpgpe", "evaluate", "--policy-file", discrete_file, "--test"});
  EXPECT_EQ(no_plugin.exit_code, 1);
  EXPECT_THAT(no_plugin.err, HasSubstr("'cartpole-discrete' of the policy file is not built in; "
                                       "load its plugin with --plugin PATH.so"));
  CommandResult with_flags = RunCommand({testing::BinDir() + "/rpgpe", "evaluate", "--policy-file",
                                         discrete_file, "--discount", "0.5"});
  EXPECT_EQ(with_flags.exit_code, 2);
  EXPECT_THAT(with_flags.err, HasSubstr("not with --discount"));
}

// A built-in environment's export, and what evaluate lets a user change:
// the parameters, the streams' seed and the horizon (then it is no longer
// the job's test), never the environment.
TEST(PolicyExportE2e, EvaluateRunsABuiltInsPolicyOnOtherParametersSeedsAndHorizons) {
  const std::string dir = MakeTempDir("rpgpe-export-builtin");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  auto stub = Connect(cluster.address());
  const std::string id = Submit(cluster.address(), {"--env", "mountain-car", "--iterations", "5",
                                                    "--samples", "10", "--test-episodes", "20"});
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  const std::string file = dir + "/car.json";
  ASSERT_EQ(cluster.Cli({"export", id, "--out", file}).exit_code, 0);
  auto evaluate = [&](std::vector<std::string> extra) {
    std::vector<std::string> argv = {
        testing::BinDir() + "/rpgpe", "evaluate", "--policy-file", file, "--output", "json"};
    argv.insert(argv.end(), extra.begin(), extra.end());
    return RunCommand(argv);
  };
  CommandResult same = evaluate({"--test"});
  ASSERT_EQ(same.exit_code, 0) << same.err;
  const nlohmann::json again = nlohmann::json::parse(same.out);
  EXPECT_EQ(again.at("mean_return").get<double>(), job.result().test_return());
  EXPECT_EQ(again.at("job_test_return").get<double>(), job.result().test_return());
  for (const std::vector<std::string>& change :
       {std::vector<std::string>{"--test", "--seed", "2"},
        std::vector<std::string>{"--test", "--env-param", "friction=0.1"},
        std::vector<std::string>{"--test", "--horizon", "20"}}) {
    SCOPED_TRACE(change[1]);
    CommandResult other = evaluate(change);
    ASSERT_EQ(other.exit_code, 0) << other.err;
    const nlohmann::json j = nlohmann::json::parse(other.out);
    EXPECT_NE(j.at("mean_return").get<double>(), job.result().test_return());
    EXPECT_TRUE(j.at("job_test_return").is_null());
  }
  CommandResult other_env = evaluate({"--env", "lq"});
  EXPECT_EQ(other_env.exit_code, 2);
  EXPECT_THAT(other_env.err, HasSubstr("env.name: the policy file's environment is "
                                       "'mountain-car', not 'lq'"));
  CommandResult bad_param = evaluate({"--env-param", "friction=-1"});
  EXPECT_EQ(bad_param.exit_code, 2);
  EXPECT_THAT(bad_param.err, HasSubstr("friction"));
}

}  // namespace
}  // namespace rpgpe
