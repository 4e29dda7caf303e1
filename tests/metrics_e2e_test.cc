// /metrics on the real daemons: a coordinator and one worker on loopback
// with --metrics-listen 127.0.0.1:0 run a small job; both endpoints are then
// scraped with a real HTTP client (cpp-httplib) and every value that must
// hold after that job is checked exactly (docs/observability.md). Also: a
// non-loopback --metrics-listen is refused (exit 2, naming the flag), and
// the coordinator's --log-format json log is one JSON object per line.
// Before httplib.h: it includes <resolv.h>, whose _res macro breaks Eigen's
// headers (which client/output/tensorboard.h includes) when they come after it.
#include "client/output/tensorboard.h"
// (the rest in the usual order)
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <httplib.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/rpc_timing.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::Connect;
using ::rpgpe::testing::IsFinal;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::ReadFile;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::Submit;
using ::rpgpe::testing::WaitForPortFile;
using ::rpgpe::testing::WaitForState;
using ::testing::HasSubstr;

// GET http://127.0.0.1:PORT/metrics; "" and a test failure when it fails.
std::string Scrape(int port) {
  httplib::Client client("127.0.0.1", port);
  httplib::Result result = client.Get("/metrics");
  EXPECT_TRUE(result) << "scrape of port " << port << ": " << httplib::to_string(result.error());
  if (!result) return "";
  EXPECT_EQ(result->status, 200);
  EXPECT_EQ(result->get_header_value("Content-Type"), "text/plain; version=0.0.4; charset=utf-8");
  return result->body;
}

// Series (name and labels, as written) -> value; checks that every family
// has its HELP and TYPE lines before its series.
std::map<std::string, double> ParseExposition(const std::string& text) {
  std::map<std::string, double> out;
  std::map<std::string, std::string> types;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("# TYPE ", 0) == 0) {
      std::istringstream t(line.substr(7));
      std::string name, type;
      t >> name >> type;
      types[name] = type;
      continue;
    }
    if (line.empty() || line[0] == '#') continue;
    const size_t space = line.rfind(' ');
    EXPECT_NE(space, std::string::npos) << line;
    const std::string series = line.substr(0, space);
    std::string family = series.substr(0, series.find('{'));
    if (types.count(family) == 0) {
      for (const char* suffix : {"_bucket", "_sum", "_count"}) {
        const std::string s = suffix;
        if (family.size() > s.size() &&
            family.compare(family.size() - s.size(), s.size(), s) == 0) {
          family = family.substr(0, family.size() - s.size());
          break;
        }
      }
      EXPECT_EQ(types[family], "histogram") << line;
    }
    const std::string value = line.substr(space + 1);
    out[series] = value == "+Inf" ? HUGE_VAL : std::stod(value);
  }
  return out;
}

// Checks a histogram's buckets against its count and sum: cumulative,
// +Inf = count, and sum within what the buckets allow (every observation
// of bucket (b_{i-1}, b_i] lies there; observations are >= 0 here).
void ExpectConsistentHistogram(const std::map<std::string, double>& m, const std::string& name) {
  const double count = m.at(name + "_count");
  const double sum = m.at(name + "_sum");
  EXPECT_EQ(m.at(name + "_bucket{le=\"+Inf\"}"), count) << name;
  std::vector<std::pair<double, double>> buckets;  // (le, cumulative)
  for (const auto& [series, value] : m) {
    const std::string prefix = name + "_bucket{le=\"";
    if (series.rfind(prefix, 0) != 0 || series == name + "_bucket{le=\"+Inf\"}") continue;
    buckets.emplace_back(std::stod(series.substr(prefix.size())), value);
  }
  std::sort(buckets.begin(), buckets.end());
  ASSERT_FALSE(buckets.empty()) << name;
  double low = 0, high = 0, below = 0, previous_le = 0;
  for (const auto& [le, cumulative] : buckets) {
    EXPECT_GE(cumulative, below) << name << " le=" << le;
    low += (cumulative - below) * previous_le;
    high += (cumulative - below) * le;
    below = cumulative;
    previous_le = le;
  }
  low += (count - below) * previous_le;
  EXPECT_GE(sum, low * (1 - 1e-12)) << name;
  if (count == below) {  // nothing beyond the last bound
    EXPECT_LE(sum, high * (1 + 1e-12)) << name;
  }
}

TEST(Metrics, CoordinatorAndWorkerCountOneJobExactly) {
  const std::string dir = MakeTempDir("metrics");
  const std::string coordinator_port_file = dir + "/coordinator.metrics.port";
  Cluster cluster(dir, {"--metrics-listen", "127.0.0.1:0", "--metrics-port-file",
                        coordinator_port_file, "--log-format", "json"});
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  const int coordinator_port = WaitForPortFile(coordinator_port_file, 20000);
  ASSERT_GT(coordinator_port, 0);
  const std::string worker_port_file = dir + "/worker.metrics.port";
  cluster.StartWorker(2,
                      {"--metrics-listen", "127.0.0.1:0", "--metrics-port-file", worker_port_file});
  ASSERT_TRUE(cluster.WaitForWorkers(1, 20000));
  const int worker_port = WaitForPortFile(worker_port_file, 20000);
  ASSERT_GT(worker_port, 0);

  // Before any job: every state is listed, at 0.
  std::map<std::string, double> before = ParseExposition(Scrape(coordinator_port));
  for (const char* state :
       {"pending", "waiting_for_workers", "running", "succeeded", "failed", "cancelled"}) {
    EXPECT_EQ(before.count(std::string("rpgpe_jobs{state=\"") + state + "\"}"), 1u) << state;
  }
  EXPECT_EQ(before.at("rpgpe_jobs{state=\"succeeded\"}"), 0);
  EXPECT_EQ(before.at("rpgpe_iterations_total"), 0);

  constexpr int kIterations = 6, kSamples = 10, kTestEpisodes = 7;
  const std::string id =
      Submit(cluster.address(),
             {"--env", "lq", "--iterations", std::to_string(kIterations), "--samples",
              std::to_string(kSamples), "--test-episodes", std::to_string(kTestEpisodes)});
  ASSERT_FALSE(id.empty());
  auto stub = Connect(cluster.address());
  const v1::Job job = WaitForState(stub.get(), id, IsFinal, 120000);
  ASSERT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();

  const std::map<std::string, double> c = ParseExposition(Scrape(coordinator_port));
  EXPECT_EQ(c.at("rpgpe_jobs{state=\"succeeded\"}"), 1);
  for (const char* state : {"pending", "waiting_for_workers", "running", "failed", "cancelled"}) {
    EXPECT_EQ(c.at(std::string("rpgpe_jobs{state=\"") + state + "\"}"), 0) << state;
  }
  EXPECT_EQ(c.at("rpgpe_iterations_total"), kIterations);
  // N samples per iteration (iid sampling), and the final test's episodes
  // (no --test-interval: no intermediate tests).
  EXPECT_EQ(c.at("rpgpe_rollouts_total{kind=\"train\"}"), kIterations * kSamples);
  EXPECT_EQ(c.at("rpgpe_rollouts_total{kind=\"test\"}"), kTestEpisodes);
  EXPECT_EQ(c.at("rpgpe_workers{state=\"available\"}"), 1);
  EXPECT_EQ(c.at("rpgpe_workers{state=\"quarantined\"}"), 0);
  // A fault-free run with one worker: no retry, no hedge (a hedge needs a
  // second worker), nobody blamed or quarantined, no verification.
  EXPECT_EQ(c.at("rpgpe_dispatch_retries_total"), 0);
  EXPECT_EQ(c.at("rpgpe_dispatch_hedges_total"), 0);
  EXPECT_EQ(c.at("rpgpe_dispatch_blamed_total"), 0);
  EXPECT_EQ(c.at("rpgpe_dispatch_verifications_total"), 0);
  EXPECT_EQ(c.at("rpgpe_quarantines_total"), 0);
  // Every attempt was answered: one dispatch latency each; at least one
  // chunk per batch (kIterations training batches and the test batch).
  const double answered = c.at("rpgpe_dispatch_seconds_count");
  EXPECT_EQ(answered, c.at("rpgpe_dispatch_attempts_total"));
  EXPECT_GE(answered, kIterations + 1);
  ExpectConsistentHistogram(c, "rpgpe_dispatch_seconds");
  EXPECT_GE(c.at("rpgpe_store_commit_seconds_count"), 1);
  ExpectConsistentHistogram(c, "rpgpe_store_commit_seconds");
  // Where the iterations' time went: every iteration once in each phase,
  // the schedule from the second on (server/iteration_phases.h); the
  // worker's own time reached the coordinator (ChunkResult.worker_micros).
  for (const char* phase : {"prepare", "dispatch", "wire", "worker", "wake", "resume", "test",
                            "estimate", "step", "publish", "schedule"}) {
    const std::string series =
        std::string("rpgpe_iteration_phase_seconds_count{phase=\"") + phase + "\"}";
    EXPECT_EQ(c.at(series), std::string(phase) == "schedule" ? kIterations - 1 : kIterations)
        << series;
  }
  EXPECT_GT(c.at("rpgpe_iteration_phase_seconds_sum{phase=\"worker\"}"), 0);
  EXPECT_GT(c.at("rpgpe_iteration_phase_seconds_sum{phase=\"wire\"}"), 0);

  // The worker ran every rollout once and answered every chunk.
  const std::map<std::string, double> w = ParseExposition(Scrape(worker_port));
  EXPECT_EQ(w.at("rpgpe_worker_rollouts_total"), kIterations * kSamples + kTestEpisodes);
  EXPECT_EQ(w.at("rpgpe_worker_chunks_total{outcome=\"ok\"}"), answered);
  EXPECT_EQ(w.at("rpgpe_worker_chunks_total{outcome=\"error\"}"), 0);
  EXPECT_EQ(w.at("rpgpe_worker_chunk_seconds_count"), answered);
  ExpectConsistentHistogram(w, "rpgpe_worker_chunk_seconds");
  EXPECT_EQ(w.at("rpgpe_worker_sessions_total"), 1);
  EXPECT_EQ(w.at("rpgpe_worker_connected"), 1);

  // --log-format json: every line of the coordinator's log is one object
  // with the documented fields; per-iteration lines are at debug level, so
  // none is in an info-level log.
  std::istringstream log(cluster.coordinator_log());
  std::string line;
  int lines = 0;
  bool saw_success = false;
  while (std::getline(log, line)) {
    ++lines;
    const nlohmann::json entry = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
    ASSERT_FALSE(entry.is_discarded()) << "not JSON: " << line;
    for (const char* field : {"time", "level", "daemon", "pid", "message"}) {
      EXPECT_TRUE(entry.contains(field)) << field << " missing in " << line;
    }
    EXPECT_EQ(entry.value("daemon", ""), "coordinator");
    const std::string message = entry.value("message", "");
    EXPECT_THAT(message, ::testing::Not(HasSubstr(" iteration "))) << line;
    saw_success = saw_success || message.find("job " + id + " succeeded") != std::string::npos;
  }
  EXPECT_GT(lines, 3);
  EXPECT_TRUE(saw_success) << cluster.coordinator_log();

  // rpgpe history --output tensorboard: one file, named as TensorBoard
  // expects, holding the file-version event and one event per iteration.
  const std::string tb = dir + "/tb";
  const CommandResult history =
      RunCommand({BinDir() + "/rpgpe", "history", id, "--coordinator", cluster.address(),
                  "--output", "tensorboard", "--tensorboard-dir", tb});
  ASSERT_EQ(history.exit_code, 0) << history.err;
  const std::string path = history.out.substr(0, history.out.find('\n'));
  EXPECT_THAT(path, ::testing::StartsWith(tb + "/events.out.tfevents."));
  const std::string file = ReadFile(path);
  ASSERT_FALSE(file.empty()) << path;
  size_t at = 0;
  int frames = 0;
  while (at + 12 <= file.size()) {
    uint64_t length = 0;
    for (int i = 7; i >= 0; --i) length = length << 8 | static_cast<uint8_t>(file[at + i]);
    ASSERT_LE(at + 16 + length, file.size());
    uint32_t crc = 0;
    for (int i = 3; i >= 0; --i) crc = crc << 8 | static_cast<uint8_t>(file[at + 12 + length + i]);
    EXPECT_EQ(crc, MaskCrc32c(Crc32c(file.substr(at + 12, length)))) << "frame " << frames;
    EXPECT_THAT(file.substr(at + 12, length),
                HasSubstr(frames == 0 ? "brain.Event:2" : "mean_return"));
    at += 16 + length;
    ++frames;
  }
  EXPECT_EQ(at, file.size());
  EXPECT_EQ(frames, 1 + kIterations);
  const CommandResult no_dir = RunCommand({BinDir() + "/rpgpe", "history", id, "--coordinator",
                                           cluster.address(), "--output", "tensorboard"});
  EXPECT_EQ(no_dir.exit_code, 2);
  EXPECT_THAT(no_dir.err, HasSubstr("--tensorboard-dir"));
}

TEST(Metrics, ANonLoopbackMetricsListenIsRefused) {
  const std::string dir = MakeTempDir("metrics-refused");
  const CommandResult coordinator =
      RunCommand({BinDir() + "/rpgpe-coordinator", "--listen", "127.0.0.1:0", "--db",
                  dir + "/jobs.db", "--metrics-listen", "0.0.0.0:9100"});
  EXPECT_EQ(coordinator.exit_code, 2) << coordinator.err;
  EXPECT_THAT(coordinator.err, HasSubstr("--metrics-listen: 0.0.0.0:9100 is not a loopback"));
  EXPECT_THAT(coordinator.err, HasSubstr("--insecure"));
  const CommandResult worker = RunCommand({BinDir() + "/rpgpe-worker", "--coordinator",
                                           "127.0.0.1:1", "--metrics-listen", "10.1.2.3:9100"});
  EXPECT_EQ(worker.exit_code, 2) << worker.err;
  EXPECT_THAT(worker.err, HasSubstr("--metrics-listen: 10.1.2.3:9100 is not a loopback"));
  const CommandResult malformed = RunCommand(
      {BinDir() + "/rpgpe-worker", "--coordinator", "127.0.0.1:1", "--metrics-listen", "9100"});
  EXPECT_EQ(malformed.exit_code, 2) << malformed.err;
  EXPECT_THAT(malformed.err, HasSubstr("--metrics-listen: must be HOST:PORT"));
  const CommandResult orphan = RunCommand({BinDir() + "/rpgpe-worker", "--coordinator",
                                           "127.0.0.1:1", "--metrics-port-file", dir + "/p"});
  EXPECT_EQ(orphan.exit_code, 2) << orphan.err;
  EXPECT_THAT(orphan.err, HasSubstr("--metrics-port-file: needs --metrics-listen"));
}

// The timing trailer rpgpe-loadtest splits a call's latency with
// (server/rpc_timing.h): only for a call that asks, and its handler's start
// and end lie inside the client's send and receive on the machine's one
// steady clock.
TEST(Metrics, ACallThatAsksGetsItsHandlersStartAndEndAndNoOtherDoes) {
  const std::string dir = MakeTempDir("metrics-timing");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty()) << cluster.coordinator_log();
  auto stub = Connect(cluster.address());
  auto ns = [](std::chrono::steady_clock::time_point t) {
    return std::chrono::duration_cast<std::chrono::nanoseconds>(t.time_since_epoch()).count();
  };
  for (const bool ask : {true, false}) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    if (ask) context.AddMetadata(kRpcTimingRequestKey, "1");
    v1::ListJobsResponse response;
    const int64_t sent = ns(std::chrono::steady_clock::now());
    ASSERT_TRUE(stub->ListJobs(&context, v1::ListJobsRequest(), &response).ok());
    const int64_t received = ns(std::chrono::steady_clock::now());
    const auto& trailers = context.GetServerTrailingMetadata();
    const auto it = trailers.find(kRpcTimingTrailerKey);
    if (!ask) {
      EXPECT_TRUE(it == trailers.end());
      continue;
    }
    ASSERT_TRUE(it != trailers.end());
    const std::string value(it->second.data(), it->second.size());
    const size_t comma = value.find(',');
    ASSERT_NE(comma, std::string::npos) << value;
    const int64_t start = std::stoll(value.substr(0, comma));
    const int64_t end = std::stoll(value.substr(comma + 1));
    EXPECT_LE(sent, start) << value;
    EXPECT_LE(start, end) << value;
    EXPECT_LE(end, received) << value;
  }
}

}  // namespace
}  // namespace rpgpe
