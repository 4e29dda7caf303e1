// Seeded-mutation fuzzing of everything a client or a worker can send: job
// specs (as JSON text and as their binary encoding, resolved and sized as
// the coordinator does), every rpgpe.v1.Coordinator request, and worker
// session streams, the latter two against a real coordinator in this
// process. The seeds are the files of tests/fuzz_corpus/; each round
// mutates one (bit flips, interesting bytes and numbers, insertions,
// deletions, splices) and checks that the answer is a clear rejection or a
// success: never a crash (the suite runs this under ASan + UBSan too), a
// hang, an INTERNAL/UNKNOWN status or an unbounded message. At the end the
// coordinator must still run a job to completion.
//
// Time-bounded: RPGPE_FUZZ_SECONDS per target (default 6); RPGPE_FUZZ_SEED
// (default 1) makes a run reproducible. A failing input is printed in hex.
#include <gmock/gmock.h>
#include <google/protobuf/text_format.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "common/environment_fingerprint.h"
#include "common/job_spec.h"
#include "common/rollout_backend.h"
#include "common/version.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "server/coordinator.h"
#include "server/job_limits.h"
#include "worker/worker_session.h"

namespace rpgpe {
namespace {

using Clock = std::chrono::steady_clock;
namespace fs = std::filesystem;

// Protobuf logs every string with invalid UTF-8 it refuses to parse; the
// fuzzer makes many.
const bool kProtobufQuiet = [] {
  google::protobuf::SetLogHandler(
      [](google::protobuf::LogLevel, const char*, int, const std::string&) {});
  return true;
}();

double FuzzSeconds() {
  const char* s = std::getenv("RPGPE_FUZZ_SECONDS");
  return s != nullptr ? std::atof(s) : 6.0;
}

uint64_t FuzzSeed() {
  const char* s = std::getenv("RPGPE_FUZZ_SEED");
  return s != nullptr ? std::strtoull(s, nullptr, 10) : 1;
}

std::string CorpusDir() {
  const char* source = std::getenv("RPGPE_SOURCE_DIR");
  return std::string(source != nullptr ? source : ".") + "/tests/fuzz_corpus";
}

std::string ReadWhole(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// Every file of a corpus directory, sorted by name (a fixed order).
std::map<std::string, std::string> Corpus(const std::string& subdir) {
  std::map<std::string, std::string> files;
  for (const fs::directory_entry& e : fs::directory_iterator(CorpusDir() + "/" + subdir)) {
    if (e.is_regular_file()) files[e.path().filename().string()] = ReadWhole(e.path());
  }
  return files;
}

template <typename Message>
Message ParseText(const std::string& text, const std::string& what) {
  Message m;
  EXPECT_TRUE(google::protobuf::TextFormat::ParseFromString(text, &m)) << what;
  return m;
}

// ------------------------------------------------------------------ mutator

class Mutator {
 public:
  explicit Mutator(uint64_t seed) : rng_(seed) {}

  size_t Below(size_t n) {
    return n == 0 ? 0 : std::uniform_int_distribution<size_t>(0, n - 1)(rng_);
  }
  bool OneIn(int n) { return Below(n) == 0; }

  // One to four byte-level edits of `input`; `pool` is spliced from.
  std::string Bytes(std::string s, const std::vector<std::string>& pool) {
    static const unsigned char kInteresting[] = {0x00, 0x01, 0x7f, 0x80, 0xff, 0x08, 0x0a, 0x12};
    static const double kDoubles[] = {std::nan(""), INFINITY, -INFINITY, 1e308,       -1e308,
                                      5e-324,       -0.0,     1e19,      2147483648.0};
    const int edits = 1 + static_cast<int>(Below(4));
    for (int e = 0; e < edits; ++e) {
      const size_t at = Below(s.size() + 1);
      switch (Below(10)) {
        case 0:
          if (!s.empty()) s[Below(s.size())] ^= static_cast<char>(1 << Below(8));
          break;
        case 1:
          if (!s.empty()) s[Below(s.size())] = static_cast<char>(Below(256));
          break;
        case 2:
          if (!s.empty()) s[Below(s.size())] = static_cast<char>(kInteresting[Below(8)]);
          break;
        case 3: {
          std::string bytes(1 + Below(8), '\0');
          for (char& c : bytes) c = static_cast<char>(Below(256));
          s.insert(at, bytes);
          break;
        }
        case 4:
          if (at < s.size()) s.erase(at, 1 + Below(std::min<size_t>(16, s.size() - at)));
          break;
        case 5:
          if (at < s.size())
            s.insert(at, s.substr(at, 1 + Below(std::min<size_t>(32, s.size() - at))));
          break;
        case 6:
          if (!pool.empty()) {
            const std::string& other = pool[Below(pool.size())];
            const size_t from = Below(other.size() + 1);
            s.insert(at, other.substr(from, Below(other.size() - from + 1)));
          }
          break;
        case 7:
          s.resize(at);
          break;
        case 8:  // a 10-byte varint (the largest), or a negative one
          s.insert(at, OneIn(2) ? std::string("\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01", 10)
                                : std::string("\xff\xff\xff\xff\x0f", 5));
          break;
        case 9: {
          const double d = kDoubles[Below(std::size(kDoubles))];
          char raw[8];
          std::memcpy(raw, &d, 8);
          if (at + 8 <= s.size()) s.replace(at, 8, raw, 8);
          break;
        }
      }
    }
    if (s.size() > (1 << 20)) s.resize(1 << 20);
    return s;
  }

  // Text edits for JSON: numbers and strings swapped for extreme ones, then
  // byte edits now and then.
  std::string Json(std::string s, const std::vector<std::string>& pool) {
    static const char* const kValues[] = {"1e309",
                                          "-1",
                                          "0",
                                          "2147483648",
                                          "-2147483649",
                                          "18446744073709551616",
                                          "\"NaN\"",
                                          "\"Infinity\"",
                                          "1e-320",
                                          "null",
                                          "true",
                                          "[]",
                                          "{}",
                                          "\"\"",
                                          "\"x\"",
                                          "99999999",
                                          "[1e308, -1e308]",
                                          "\"\\u0000\\n\\u001b[31m\""};
    const int edits = 1 + static_cast<int>(Below(3));
    for (int e = 0; e < edits; ++e) {
      const size_t colon = s.find(':', Below(s.size() + 1));
      if (colon != std::string::npos && !OneIn(4)) {
        const size_t end = s.find_first_of(",}", colon + 1);
        const std::string value = OneIn(6)
                                      ? absl::StrCat("\"", std::string(1 + Below(5000), 'a'), "\"")
                                      : kValues[Below(std::size(kValues))];
        s.replace(colon + 1, (end == std::string::npos ? s.size() : end) - colon - 1, value);
      } else {
        s = Bytes(std::move(s), pool);
      }
    }
    return s;
  }

 private:
  std::mt19937_64 rng_;
};

std::string Hex(const std::string& bytes) {
  return absl::BytesToHexString(bytes.substr(0, 2048)) + (bytes.size() > 2048 ? "..." : "");
}

// ------------------------------------------------------------------ specs

// What the coordinator does with a spec before storing it; any status is
// fine, a crash is not.
void CheckSpec(const v1::JobSpec& proto) {
  JobRequest request = JobRequestFromProto(proto);
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  if (!spec.ok()) {
    EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument) << spec.status();
    EXPECT_LE(spec.status().message().size(), 4096u);
    return;
  }
  absl::StatusOr<int> d = ParameterDimension(spec->problem);
  ASSERT_TRUE(d.ok()) << "a resolved spec has no dimension: " << d.status();
  const JobLimits limits = DefaultJobLimits(int64_t{8} << 30, 64 << 20);
  (void)CheckJobLimits(*spec, *d, limits);
  // The stored form decodes to the same spec.
  absl::StatusOr<JobSpec> decoded = DecodeJobSpec(JobSpecToProto(*spec));
  ASSERT_TRUE(decoded.ok()) << decoded.status();
}

TEST(Fuzz, JobSpecsAsJsonAndAsBytes) {
  std::vector<std::string> json, bytes;
  for (const auto& [name, text] : Corpus("specs")) {
    json.push_back(text);
    absl::StatusOr<v1::JobSpec> proto = JobSpecProtoFromJson(text);
    if (proto.ok()) bytes.push_back(proto->SerializeAsString());
  }
  for (const auto& [name, text] : Corpus("requests")) {
    if (name.rfind("SubmitJob", 0) == 0) {
      bytes.push_back(ParseText<v1::SubmitJobRequest>(text, name).spec().SerializeAsString());
    }
  }
  ASSERT_FALSE(json.empty());
  ASSERT_FALSE(bytes.empty());
  Mutator mutate(FuzzSeed());
  const Clock::time_point end =
      Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(FuzzSeconds() * 1000));
  int64_t rounds = 0, parsed = 0, resolved = 0;
  while (Clock::now() < end && !::testing::Test::HasFailure()) {
    ++rounds;
    const bool as_json = mutate.OneIn(2);
    const std::string input = as_json ? mutate.Json(json[mutate.Below(json.size())], json)
                                      : mutate.Bytes(bytes[mutate.Below(bytes.size())], bytes);
    v1::JobSpec proto;
    if (as_json) {
      absl::StatusOr<v1::JobSpec> p = JobSpecProtoFromJson(input);
      if (!p.ok()) {
        EXPECT_EQ(p.status().code(), absl::StatusCode::kInvalidArgument);
        continue;
      }
      proto = *std::move(p);
    } else if (!proto.ParseFromString(input)) {
      continue;
    }
    ++parsed;
    SCOPED_TRACE(absl::StrCat(as_json ? "json " : "bytes ", Hex(input)));
    CheckSpec(proto);
    resolved += ResolveJobSpec(JobRequestFromProto(proto)).ok();
  }
  std::cout << "[ fuzz     ] specs: " << rounds << " inputs, " << parsed << " parsed, " << resolved
            << " valid (seed " << FuzzSeed() << ")" << std::endl;
  EXPECT_GT(resolved, 0) << "no mutation was valid: the fuzzer never got past validation";
}

// ------------------------------------------------------------------ coordinator

// A coordinator in this process, on 127.0.0.1:PORT, with a job store in a
// temporary directory and limits a fuzzer cannot exhaust.
class InProcessCoordinator {
 public:
  InProcessCoordinator() {
    dir_ = ::testing::TempDir() + "/rpgpe-fuzz-" + std::to_string(getpid());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    CoordinatorOptions options;
    options.db = dir_ + "/jobs.db";
    options.heartbeat_interval_ms = 100;
    options.heartbeat_timeout_ms = 1000;
    options.jobs.max_running_jobs = 4;
    options.jobs.limits.max_job_bytes = 128 << 20;
    options.jobs.limits.max_total_bytes = 256 << 20;
    absl::StatusOr<std::unique_ptr<Coordinator>> c = Coordinator::Create(options);
    EXPECT_TRUE(c.ok()) << c.status();
    if (!c.ok()) return;
    coordinator_ = *std::move(c);
    grpc::ServerBuilder builder;
    int port = 0;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    for (grpc::Service* s : coordinator_->services()) builder.RegisterService(s);
    builder.SetMaxReceiveMessageSize(options.max_message_bytes);
    server_ = builder.BuildAndStart();
    address_ = "127.0.0.1:" + std::to_string(port);
    EXPECT_TRUE(coordinator_->Start().ok());
    channel_ = grpc::CreateChannel(address_, grpc::InsecureChannelCredentials());
    stub_ = v1::Coordinator::NewStub(channel_);
    hub_ = v1::WorkerHub::NewStub(channel_);
  }
  ~InProcessCoordinator() {
    if (coordinator_) coordinator_->Shutdown();
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
    coordinator_.reset();
    fs::remove_all(dir_);
  }

  const std::string& address() const { return address_; }
  v1::Coordinator::Stub* stub() { return stub_.get(); }
  v1::WorkerHub::Stub* hub() { return hub_.get(); }

 private:
  std::string dir_;
  std::unique_ptr<Coordinator> coordinator_;
  std::unique_ptr<grpc::Server> server_;
  std::string address_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
  std::unique_ptr<v1::WorkerHub::Stub> hub_;
};

std::unique_ptr<grpc::ClientContext> Context(int timeout_ms) {
  auto context = std::make_unique<grpc::ClientContext>();
  context->set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(timeout_ms));
  return context;
}

// The codes a request may be answered with. INTERNAL, UNKNOWN, DATA_LOSS and
// UNIMPLEMENTED would mean a bug (or an unhandled case) on our side.
void ExpectClearAnswer(const grpc::Status& s, const std::string& method) {
  switch (s.error_code()) {
    case grpc::StatusCode::OK:
    case grpc::StatusCode::INVALID_ARGUMENT:
    case grpc::StatusCode::NOT_FOUND:
    case grpc::StatusCode::FAILED_PRECONDITION:
    case grpc::StatusCode::RESOURCE_EXHAUSTED:
    case grpc::StatusCode::DEADLINE_EXCEEDED:  // a watch of a job that keeps waiting
    case grpc::StatusCode::OUT_OF_RANGE:
      break;
    default:
      ADD_FAILURE() << method << " answered " << s.error_code() << ": " << s.error_message();
  }
  EXPECT_LE(s.error_message().size(), 4200u) << method;
}

using Sender = std::function<grpc::Status(const std::string& bytes, bool* parsed)>;

// Parses `bytes` as the request type and calls the method.
template <typename Request, typename Response>
Sender Unary(v1::Coordinator::Stub* stub,
             grpc::Status (v1::Coordinator::Stub::*method)(grpc::ClientContext*, const Request&,
                                                           Response*)) {
  return [stub, method](const std::string& bytes, bool* parsed) {
    Request request;
    *parsed = request.ParseFromString(bytes);
    if (!*parsed) return grpc::Status::OK;
    Response response;
    return (stub->*method)(Context(5000).get(), request, &response);
  };
}

TEST(Fuzz, EveryCoordinatorRequestAndWorkerSessions) {
  InProcessCoordinator coordinator;
  ASSERT_FALSE(coordinator.address().empty());
  v1::Coordinator::Stub* stub = coordinator.stub();

  std::map<std::string, Sender> senders = {
      {"SubmitJob", Unary(stub, &v1::Coordinator::Stub::SubmitJob)},
      {"GetJob", Unary(stub, &v1::Coordinator::Stub::GetJob)},
      {"ListJobs", Unary(stub, &v1::Coordinator::Stub::ListJobs)},
      {"CancelJob", Unary(stub, &v1::Coordinator::Stub::CancelJob)},
      {"DeleteJob", Unary(stub, &v1::Coordinator::Stub::DeleteJob)},
      {"ResumeJob", Unary(stub, &v1::Coordinator::Stub::ResumeJob)},
      {"ForkJob", Unary(stub, &v1::Coordinator::Stub::ForkJob)},
      {"GetHistory", Unary(stub, &v1::Coordinator::Stub::GetHistory)},
      {"GetResult", Unary(stub, &v1::Coordinator::Stub::GetResult)},
      {"ListWorkers", Unary(stub, &v1::Coordinator::Stub::ListWorkers)},
      {"ReleaseWorker", Unary(stub, &v1::Coordinator::Stub::ReleaseWorker)},
      {"QuarantineWorker", Unary(stub, &v1::Coordinator::Stub::QuarantineWorker)},
      {"WatchJob",
       [stub](const std::string& bytes, bool* parsed) {
         v1::WatchJobRequest request;
         *parsed = request.ParseFromString(bytes);
         if (!*parsed) return grpc::Status::OK;
         std::unique_ptr<grpc::ClientContext> context = Context(300);
         auto reader = stub->WatchJob(context.get(), request);
         v1::WatchJobEvent event;
         for (int n = 0; n < 1000 && reader->Read(&event); ++n) {
         }
         context->TryCancel();
         const grpc::Status s = reader->Finish();
         // CANCELLED: our own TryCancel of a watch that was still open.
         return s.error_code() == grpc::StatusCode::CANCELLED ? grpc::Status::OK : s;
       }},
  };
  // Seeds per method (SubmitJobMlp seeds SubmitJob too).
  std::map<std::string, std::vector<std::string>> seeds;
  std::vector<std::string> pool;
  for (const auto& [file, text] : Corpus("requests")) {
    std::string method = file.substr(0, file.find('.'));
    if (method.rfind("SubmitJob", 0) == 0) method = "SubmitJob";
    ASSERT_TRUE(senders.count(method)) << file << " names no method";
    std::string bytes;
    if (method == "SubmitJob")
      bytes = ParseText<v1::SubmitJobRequest>(text, file).SerializeAsString();
    if (method == "GetJob") bytes = ParseText<v1::GetJobRequest>(text, file).SerializeAsString();
    if (method == "CancelJob")
      bytes = ParseText<v1::CancelJobRequest>(text, file).SerializeAsString();
    if (method == "DeleteJob")
      bytes = ParseText<v1::DeleteJobRequest>(text, file).SerializeAsString();
    if (method == "ResumeJob")
      bytes = ParseText<v1::ResumeJobRequest>(text, file).SerializeAsString();
    if (method == "ForkJob") bytes = ParseText<v1::ForkJobRequest>(text, file).SerializeAsString();
    if (method == "GetHistory")
      bytes = ParseText<v1::GetHistoryRequest>(text, file).SerializeAsString();
    if (method == "GetResult")
      bytes = ParseText<v1::GetResultRequest>(text, file).SerializeAsString();
    if (method == "WatchJob")
      bytes = ParseText<v1::WatchJobRequest>(text, file).SerializeAsString();
    if (method == "ReleaseWorker") {
      bytes = ParseText<v1::ReleaseWorkerRequest>(text, file).SerializeAsString();
    }
    if (method == "QuarantineWorker") {
      bytes = ParseText<v1::QuarantineWorkerRequest>(text, file).SerializeAsString();
    }
    seeds[method].push_back(bytes);
    pool.push_back(bytes);
  }
  for (const auto& [method, sender] : senders) {
    EXPECT_TRUE(seeds.count(method)) << "tests/fuzz_corpus/requests has no seed for " << method;
  }
  std::vector<std::string> session_seeds;
  for (const auto& [file, text] : Corpus("session")) {
    session_seeds.push_back(ParseText<v1::WorkerMessage>(text, file).SerializeAsString());
    pool.push_back(session_seeds.back());
  }

  Mutator mutate(FuzzSeed() * 7919 + 1);
  const Clock::time_point end =
      Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(FuzzSeconds() * 1000));
  std::map<std::string, int64_t> calls;
  std::map<grpc::StatusCode, int64_t> codes;
  int64_t sessions = 0, welcomed = 0;
  while (Clock::now() < end && !::testing::Test::HasFailure()) {
    if (mutate.OneIn(5)) {
      // A worker session: a hello (mostly a mutated one), then a few
      // mutated messages, then the end of the stream.
      ++sessions;
      std::unique_ptr<grpc::ClientContext> context = Context(300);
      auto stream = coordinator.hub()->Session(context.get());
      std::vector<std::string> sent;
      const int messages = 1 + static_cast<int>(mutate.Below(6));
      for (int m = 0; m < messages; ++m) {
        const std::string& seed = m == 0 && !mutate.OneIn(4)
                                      ? session_seeds[2]  // hello
                                      : session_seeds[mutate.Below(session_seeds.size())];
        const std::string bytes = mutate.OneIn(3) ? seed : mutate.Bytes(seed, pool);
        v1::WorkerMessage message;
        if (!message.ParseFromString(bytes)) continue;
        sent.push_back(bytes);
        if (!stream->Write(message)) break;
      }
      stream->WritesDone();
      v1::CoordinatorMessage answer;
      while (stream->Read(&answer)) welcomed += answer.has_welcome();
      const grpc::Status s = stream->Finish();
      ++codes[s.error_code()];
      // A session may also end CANCELLED (our deadline while it is open) or
      // DATA_LOSS (a result for a chunk it was not sent).
      if (s.error_code() != grpc::StatusCode::CANCELLED &&
          s.error_code() != grpc::StatusCode::DATA_LOSS) {
        std::string trace;
        for (const std::string& b : sent) absl::StrAppend(&trace, Hex(b), " ");
        SCOPED_TRACE("session " + trace);
        ExpectClearAnswer(s, "Session");
      }
      continue;
    }
    auto it = senders.begin();
    std::advance(it, mutate.Below(senders.size()));
    const std::string& method = it->first;
    const std::vector<std::string>& method_seeds = seeds[method];
    const std::string seed =
        method_seeds.empty() ? "" : method_seeds[mutate.Below(method_seeds.size())];
    const std::string bytes = mutate.OneIn(8) ? seed : mutate.Bytes(seed, pool);
    bool parsed = false;
    const grpc::Status s = it->second(bytes, &parsed);
    if (!parsed) continue;
    ++calls[method];
    ++codes[s.error_code()];
    SCOPED_TRACE(absl::StrCat(method, " ", Hex(bytes)));
    ExpectClearAnswer(s, method);
  }
  std::string summary;
  for (const auto& [method, n] : calls) absl::StrAppend(&summary, method, " ", n, ", ");
  std::cout << "[ fuzz     ] requests: " << summary << sessions << " sessions (" << welcomed
            << " welcomed); codes:";
  for (const auto& [code, n] : codes) std::cout << " " << code << "=" << n;
  std::cout << " (seed " << FuzzSeed() << ")" << std::endl;
  for (const auto& [method, sender] : senders) EXPECT_GT(calls[method], 0) << method;
  EXPECT_GT(welcomed, 0) << "no fuzzed session got past its hello";

  // Still healthy: the fuzzed jobs are cancelled, and a real job runs to the
  // end on a real worker session.
  v1::ListJobsResponse jobs;
  ASSERT_TRUE(stub->ListJobs(Context(5000).get(), v1::ListJobsRequest(), &jobs).ok());
  for (const v1::JobSummary& job : jobs.jobs()) {
    v1::CancelJobRequest cancel;
    cancel.set_job_id(job.id());
    v1::Job ignored;
    (void)stub->CancelJob(Context(5000).get(), cancel, &ignored);
  }
  v1::SubmitJobRequest submit;
  submit.mutable_spec()->mutable_env()->set_name("lq");
  submit.mutable_spec()->set_iterations(3);
  submit.mutable_spec()->set_wait_for_env(true);  // the worker joins below
  v1::SubmitJobResponse submitted;
  ASSERT_TRUE(stub->SubmitJob(Context(5000).get(), submit, &submitted).ok());
  InProcessBackend backend(1);
  WorkerSessionOptions worker;
  worker.coordinator = coordinator.address();
  absl::StatusOr<std::vector<EnvironmentInfo>> catalog = FingerprintedCatalog();
  ASSERT_TRUE(catalog.ok()) << catalog.status();
  worker.hello = {"fuzz-check", 1, VersionString(), *catalog};
  WorkerSession session(worker, &backend);
  session.Start();
  v1::Job job;
  const Clock::time_point deadline = Clock::now() + std::chrono::seconds(60);
  while (Clock::now() < deadline) {
    v1::GetJobRequest get;
    get.set_job_id(submitted.job_id());
    if (stub->GetJob(Context(5000).get(), get, &job).ok() &&
        job.state() == v1::JOB_STATE_SUCCEEDED) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(job.state(), v1::JOB_STATE_SUCCEEDED) << job.error();
  session.Stop(std::chrono::milliseconds(1000));
}

}  // namespace
}  // namespace rpgpe
