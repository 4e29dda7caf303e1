// rpgpe-faulty-worker: a rollout worker that misbehaves on purpose, for the
// reliability and chaos tests. It speaks the worker-session protocol itself
// (RawSession: plaintext, loopback), computes every chunk honestly with the
// real evaluator, and then, for a `--fault-probability` share of the chunks,
// spoils the answer the way `--fault` says:
//
//   honest         never (a plain worker, for comparison)
//   error          FAILED_PRECONDITION "injected worker fault"
//   absurd         every return 1e308 (finite; makes the step non-finite)
//   huge           the return of sample i 1e150 x (i + 1): finite, distinct,
//                  and absurd enough to pass the step, but outside every
//                  bounded reward range's ReturnBounds (common/rollout.h)
//   wrong-binding  the result echoes iteration + 1 (a reply to another request)
//   wrong-values   plausible but wrong: each return scaled by 1 - 1e-3, toward
//                  0, so within every ReturnBounds (common/rollout.h) that
//                  holds the honest one (they all hold 0)
//   reversed       the right returns in the reverse order
//   zeros          every return 0
//   halved         every return halved: plausible (within every ReturnBounds
//                  that holds the honest one) and unlike any lie of mixed, so
//                  a second liar beside a mixed one does not agree with it by
//                  chance (two liars answering the same values collude)
//   stall          no answer at all (heartbeats go on)
//   mixed          one of the above but honest, huge and halved, drawn per chunk
//                  (kMixedKinds: huge came later, and drawing it too would
//                  change the chaos tests' draws)
//
// It announces the built-in environments with their fingerprints, as a real
// worker does. With `--nudge-env NAME` it is another build of NAME: every
// return of NAME is moved to the next double above it, in its answers and in
// its fingerprint's probe rollouts alike (as another libm could make), so a
// coordinator must keep it out of jobs bound to the real build.
//
// Lying about what it is (issue 27's findings; it still answers honestly):
//   --poison-env NAME        announces NAME with its real fingerprint but a
//                            descriptor of default horizon 2 and discount 0.5
//   --fake-fingerprint NAME  announces NAME with a made-up fingerprint
//   --rename-every-ms MS     leaves and joins again under a fresh name
//                            (NAME-r1, NAME-r2, ...) every MS ms: a new
//                            identity each time (without mTLS)
//
// Each spoiled chunk appends a line "FAULT <kind> <job> <iteration> [b, e)"
// to --fault-log, so a test can count what it injected. When the stream ends
// (the coordinator restarted, say) it dials again.
#include <signal.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <mutex>
#include <random>
#include <string>
#include <thread>

#include "absl/strings/str_cat.h"
#include "common/environment_fingerprint.h"
#include "common/rollout_backend.h"
#include "proto/convert.h"
#include "tests/support/session.h"
#include "worker/chunk_evaluator.h"

namespace rpgpe::testing {
namespace {

const char* const kMixedKinds[] = {"error",    "absurd", "wrong-binding", "wrong-values",
                                   "reversed", "zeros",  "stall"};

struct Options {
  std::string coordinator;
  std::string name = "faulty-worker";
  std::string fault = "error";
  double probability = 1.0;
  uint64_t seed = 1;
  std::string fault_log;
  std::string nudge_env;
  std::string poison_env;
  std::string fake_fingerprint_env;
  int64_t rename_every_ms = 0;
};

double Nudge(double ret) { return std::nextafter(ret, INFINITY); }

std::atomic<bool> g_stop{false};

class FaultyWorker {
 public:
  explicit FaultyWorker(Options options) : options_(std::move(options)), rng_(options_.seed) {
    absl::StatusOr<std::vector<EnvironmentInfo>> catalog = FingerprintedCatalog();
    if (!catalog.ok()) {
      std::cerr << "faulty worker: " << catalog.status() << std::endl;
      std::exit(1);
    }
    for (EnvironmentInfo& e : *catalog) {
      if (e.name == options_.poison_env) {
        e.defaults.horizon = 2;
        e.defaults.discount = 0.5;
      }
      if (e.name == options_.fake_fingerprint_env) e.fingerprint = "p1:0123456789abcdef";
      if (e.name == options_.nudge_env) {
        std::vector<RolloutResult> probes = *FingerprintProbeResults(e.name);
        for (RolloutResult& r : probes) r.ret = Nudge(r.ret);
        e.fingerprint = FingerprintOf(probes);
      }
      std::cerr << "faulty worker offers " << e.name << " " << e.version << " (" << e.fingerprint
                << ")" << std::endl;
      environments_.push_back(EnvironmentInfoToProto(e));
    }
  }

  void Run() {
    while (!g_stop.load()) {
      ServeOnce();
      if (!g_stop.load()) std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }

 private:
  void ServeOnce() {
    RawSession session(options_.coordinator);
    std::string name = options_.name;
    if (options_.rename_every_ms > 0 && sessions_ > 0) {
      name = absl::StrCat(options_.name, "-r", sessions_);
    }
    ++sessions_;
    const auto joined = std::chrono::steady_clock::now();
    if (!session.Hello(name, 1, "faulty", environments_)) return;
    std::optional<v1::CoordinatorMessage> welcome =
        session.ReadUntil(v1::CoordinatorMessage::kWelcome, std::chrono::seconds(5));
    if (!welcome.has_value()) return;
    const int64_t interval_ms = std::max<int64_t>(welcome->welcome().heartbeat_interval_ms(), 10);
    std::cerr << "faulty worker " << name << " joined as " << welcome->welcome().worker_id()
              << " (fault " << options_.fault << ", p " << options_.probability << ")" << std::endl;
    std::atomic<bool> session_over{false};
    std::thread heartbeats([&] {
      while (!session_over.load() && !g_stop.load()) {
        v1::WorkerMessage beat;
        beat.mutable_heartbeat();
        if (!session.Write(beat)) break;
        for (int64_t slept = 0; slept < interval_ms && !session_over.load(); slept += 10) {
          std::this_thread::sleep_for(std::chrono::milliseconds(10));
        }
      }
    });
    while (!g_stop.load() && !session.ended()) {
      if (options_.rename_every_ms > 0 && std::chrono::steady_clock::now() - joined >
                                              std::chrono::milliseconds(options_.rename_every_ms)) {
        break;  // leave; Run joins again under the next name
      }
      std::optional<v1::CoordinatorMessage> m = session.Read(std::chrono::milliseconds(100));
      if (!m.has_value() || !m->has_chunk()) continue;
      std::optional<v1::ChunkResult> answer = Answer(m->chunk());
      if (answer.has_value()) {
        v1::WorkerMessage out;
        *out.mutable_result() = *std::move(answer);
        if (!session.Write(out)) break;
      }
    }
    session_over = true;
    heartbeats.join();
  }

  // The chunk's answer, spoiled or not; nullopt to stall.
  std::optional<v1::ChunkResult> Answer(const v1::ChunkRequest& request) {
    v1::ChunkResult result;
    result.set_chunk_id(request.chunk_id());
    *result.mutable_binding() = request.binding();
    absl::StatusOr<OwnedRolloutBatch> chunk = ChunkRequestFromProto(request);
    absl::StatusOr<std::vector<RolloutResult>> honest =
        chunk.ok() ? EvaluateChunk(&backend_, *chunk, nullptr)
                   : absl::StatusOr<std::vector<RolloutResult>>(chunk.status());
    if (!honest.ok()) {
      result.set_error_code(static_cast<int>(honest.status().code()));
      result.set_error_message(std::string(honest.status().message()));
      return result;
    }
    std::vector<RolloutResult> values = *std::move(honest);
    if (request.problem().env().name() == options_.nudge_env) {
      for (RolloutResult& r : values) r.ret = Nudge(r.ret);
    }
    const std::string kind = Draw();
    if (!kind.empty()) Log(kind, request.binding());
    if (kind == "stall") return std::nullopt;
    if (kind == "error") {
      result.set_error_code(static_cast<int>(absl::StatusCode::kFailedPrecondition));
      result.set_error_message("injected worker fault");
      return result;
    }
    if (kind == "wrong-binding") {
      result.mutable_binding()->set_iteration(request.binding().iteration() + 1);
    }
    if (kind == "reversed") std::reverse(values.begin(), values.end());
    for (size_t i = 0; i < values.size(); ++i) {
      RolloutResult& r = values[i];
      if (kind == "absurd") r.ret = 1e308;
      if (kind == "huge") r.ret = 1e150 * static_cast<double>(request.binding().begin() + i + 1);
      if (kind == "wrong-values") r.ret *= 1.0 - 1e-3;
      if (kind == "zeros") r.ret = 0.0;
      if (kind == "halved") r.ret *= 0.5;
      v1::SampleResult* out = result.add_results();
      out->set_ret(r.ret);
      out->set_steps(r.steps);
    }
    return result;
  }

  // The fault for the next chunk ("" for an honest answer).
  std::string Draw() {
    if (options_.fault == "honest") return "";
    if (std::uniform_real_distribution<double>(0, 1)(rng_) >= options_.probability) return "";
    if (options_.fault != "mixed") return options_.fault;
    return kMixedKinds[std::uniform_int_distribution<int>(0, std::size(kMixedKinds) - 1)(rng_)];
  }

  void Log(const std::string& kind, const v1::ChunkBinding& b) {
    std::cerr << "FAULT " << kind << " " << b.job_id() << " " << b.iteration() << " [" << b.begin()
              << ", " << b.end() << ")" << std::endl;
    if (options_.fault_log.empty()) return;
    std::ofstream log(options_.fault_log, std::ios::app);
    log << "FAULT " << kind << " " << b.job_id() << " " << b.iteration() << " [" << b.begin()
        << ", " << b.end() << ")\n";
  }

  const Options options_;
  std::vector<v1::EnvironmentDescriptor> environments_;  // what the hello announces
  std::mt19937_64 rng_;
  int sessions_ = 0;  // sessions opened so far
  InProcessBackend backend_{1};
};

}  // namespace
}  // namespace rpgpe::testing

int main(int argc, char** argv) {
  rpgpe::testing::Options options;
  CLI::App app{"rpgpe-faulty-worker: a worker that misbehaves on purpose (tests only)"};
  app.add_option("--coordinator", options.coordinator, "HOST:PORT (plaintext)")->required();
  app.add_option("--name", options.name, "worker name (given twice, the last wins)")
      ->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
  app.add_option("--fault", options.fault, "what to spoil (see the source)")
      ->check(CLI::IsMember({"honest", "error", "absurd", "wrong-binding", "wrong-values",
                             "reversed", "zeros", "stall", "huge", "halved", "mixed"}));
  app.add_option("--fault-probability", options.probability, "share of chunks spoiled")
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--seed", options.seed, "seed of the fault draws");
  app.add_option("--fault-log", options.fault_log, "append one line per injected fault");
  app.add_option("--nudge-env", options.nudge_env,
                 "be another build of this environment: its returns one ulp higher");
  app.add_option("--poison-env", options.poison_env,
                 "announce this environment with horizon 2 and discount 0.5 (real fingerprint)");
  app.add_option("--fake-fingerprint", options.fake_fingerprint_env,
                 "announce this environment with a made-up fingerprint");
  app.add_option("--rename-every-ms", options.rename_every_ms,
                 "leave and join again under a fresh name every MS ms");
  app.add_option(
      "--threads", [](const CLI::results_t&) { return true; }, "ignored (one)");
  CLI11_PARSE(app, argc, argv);
  signal(SIGPIPE, SIG_IGN);
  struct sigaction action = {};
  action.sa_handler = [](int) { rpgpe::testing::g_stop = true; };
  sigaction(SIGTERM, &action, nullptr);
  sigaction(SIGINT, &action, nullptr);
  rpgpe::testing::FaultyWorker(options).Run();
  return 0;
}
