// Transport security against the real binaries on loopback: TLS, mutual
// TLS, bearer tokens, the listen-address policy, message size limits and the
// plaintext health port. Certificates are made at test time with openssl.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/ascii.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/process.h"
#include "tests/support/rpc.h"
#include "transport/transport.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::RunCommand;
using ::rpgpe::testing::WaitForPortFile;
using ::testing::HasSubstr;
using ::testing::Not;
using ::testing::StartsWith;

using ::rpgpe::testing::FreeLoopbackPort;
using ::rpgpe::testing::HealthStatus;
using ::rpgpe::testing::ReadFile;

// A CA, a node certificate it signs (SAN 127.0.0.1 and localhost, for both
// server and client use), and a second CA with a client certificate of its
// own (the intruder).
void MakePki(const std::string& dir) {
  const std::string script = R"(set -e
cd ")" + dir + R"("
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$1" 2>/dev/null; }
ca() { key "$1.key"; openssl req -x509 -new -key "$1.key" -out "$1.pem" -days 2 -subj "/CN=$1" 2>/dev/null; }
leaf() {
  key "$2.key"
  openssl req -new -key "$2.key" -out "$2.csr" -subj "/CN=$2" 2>/dev/null
  printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n' > "$2.ext"
  openssl x509 -req -in "$2.csr" -CA "$1.pem" -CAkey "$1.key" -CAcreateserial -out "$2.pem" -days 2 -extfile "$2.ext" 2>/dev/null
}
ca cluster-ca
leaf cluster-ca node
leaf cluster-ca client
ca other-ca
leaf other-ca intruder
printf 'the-right-token\n' > token
)";
  const CommandResult r = RunCommand({"/bin/sh", "-c", script});
  ASSERT_EQ(r.exit_code, 0) << r.err;
}

class SecureCluster : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new std::string(MakeTempDir("rpgpe-sec"));
    MakePki(*dir_);
    // mTLS + token: the strictest setting, on the coordinator and a worker.
    const std::vector<std::string> secure = {
        "--tls-cert",    *dir_ + "/node.pem",       "--tls-key", *dir_ + "/node.key",
        "--tls-ca",      *dir_ + "/cluster-ca.pem", "--mtls",    "--auth-token-file",
        *dir_ + "/token"};
    std::vector<std::string> argv = {BinDir() + "/rpgpe-coordinator",
                                     "--listen",
                                     "127.0.0.1:0",
                                     "--db",
                                     *dir_ + "/jobs.db",
                                     "--port-file",
                                     *dir_ + "/coordinator.port",
                                     "--heartbeat-interval-ms",
                                     "100",
                                     "--max-message-mb",
                                     "1"};
    argv.insert(argv.end(), secure.begin(), secure.end());
    coordinator_ = ChildProcess::Start(argv, *dir_ + "/coordinator.log").release();
    const int port = WaitForPortFile(*dir_ + "/coordinator.port", 20000);
    ASSERT_GT(port, 0) << ReadFile(*dir_ + "/coordinator.log");
    address_ = new std::string("127.0.0.1:" + std::to_string(port));
    // The worker dials the coordinator over mTLS with the token; it listens
    // on nothing.
    std::vector<std::string> wargv = {BinDir() + "/rpgpe-worker", "--coordinator", *address_,
                                      "--threads", "1"};
    wargv.insert(wargv.end(), secure.begin(), secure.end());
    worker_ = ChildProcess::Start(wargv, *dir_ + "/worker.log").release();
  }
  static void TearDownTestSuite() {
    delete worker_;
    delete coordinator_;
  }

  // A client with the given certificate files ("" = none) and token.
  static std::unique_ptr<v1::Coordinator::Stub> Client(const std::string& ca,
                                                       const std::string& cert,
                                                       const std::string& token) {
    TransportOptions o;
    if (!ca.empty()) o.tls_ca = *dir_ + "/" + ca + ".pem";
    if (!cert.empty()) {
      o.tls_cert = *dir_ + "/" + cert + ".pem";
      o.tls_key = *dir_ + "/" + cert + ".key";
    }
    unsetenv("RPGPE_AUTH_TOKEN");
    EXPECT_TRUE(ResolveTransport(&o, false).ok());
    o.token = token;
    return v1::Coordinator::NewStub(ChannelFor(*address_, o));
  }

  static grpc::Status List(v1::Coordinator::Stub* stub, v1::ListWorkersResponse* out = nullptr) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    v1::ListWorkersRequest request;
    v1::ListWorkersResponse response;
    grpc::Status s = stub->ListWorkers(&context, request, &response);
    if (out != nullptr) *out = response;
    return s;
  }

  static std::string* dir_;
  static std::string* address_;
  static ChildProcess* coordinator_;
  static ChildProcess* worker_;
};

std::string* SecureCluster::dir_ = nullptr;
std::string* SecureCluster::address_ = nullptr;
ChildProcess* SecureCluster::coordinator_ = nullptr;
ChildProcess* SecureCluster::worker_ = nullptr;

TEST_F(SecureCluster, RightCertificateAndTokenSucceedAndAJobRunsOverMtls) {
  auto stub = Client("cluster-ca", "client", "the-right-token");
  // The worker registered over mTLS with its token.
  v1::ListWorkersResponse workers;
  for (int i = 0; i < 200; ++i) {
    ASSERT_TRUE(List(stub.get(), &workers).ok());
    if (workers.workers_size() == 1) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(workers.workers_size(), 1) << ReadFile(*dir_ + "/worker.log");
  // Under mTLS the worker's identity (what quarantine is keyed on) is its
  // certificate's subject, not its name or host (renaming cannot shed it).
  EXPECT_THAT(workers.workers(0).identity(), StartsWith("cert:"));
  EXPECT_THAT(workers.workers(0).identity(), HasSubstr("CN=node"));
  EXPECT_THAT(workers.workers(0).identity(), Not(HasSubstr("@127.0.0.1")));
  // The CLI with the same files and token submits a job that the
  // coordinator runs on the worker (over the worker's mTLS session).
  const std::vector<std::string> tls = {"--coordinator",     *address_,
                                        "--tls-ca",          *dir_ + "/cluster-ca.pem",
                                        "--tls-cert",        *dir_ + "/client.pem",
                                        "--tls-key",         *dir_ + "/client.key",
                                        "--auth-token-file", *dir_ + "/token"};
  std::vector<std::string> submit = {BinDir() + "/rpgpe", "submit", "--env",     "lq",
                                     "--iterations",      "3",      "--samples", "4"};
  submit.insert(submit.end(), tls.begin(), tls.end());
  const CommandResult id = RunCommand(submit);
  ASSERT_EQ(id.exit_code, 0) << id.err;
  std::vector<std::string> watch = {BinDir() + "/rpgpe", "watch",
                                    std::string(absl::StripAsciiWhitespace(id.out))};
  watch.insert(watch.end(), tls.begin(), tls.end());
  const CommandResult w = RunCommand(watch);
  EXPECT_EQ(w.exit_code, 0) << w.out << w.err;
}

TEST_F(SecureCluster, NoTokenOrAWrongTokenIsUnauthenticated) {
  const grpc::Status none = List(Client("cluster-ca", "client", "").get());
  EXPECT_EQ(none.error_code(), grpc::StatusCode::UNAUTHENTICATED) << none.error_message();
  const grpc::Status wrong = List(Client("cluster-ca", "client", "the-wrong-token").get());
  EXPECT_EQ(wrong.error_code(), grpc::StatusCode::UNAUTHENTICATED) << wrong.error_message();
  const grpc::Status prefix = List(Client("cluster-ca", "client", "the-right-toke").get());
  EXPECT_EQ(prefix.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  // And the CLI says so.
  const CommandResult cli =
      RunCommand({BinDir() + "/rpgpe", "list", "--coordinator", *address_, "--tls-ca",
                  *dir_ + "/cluster-ca.pem", "--tls-cert", *dir_ + "/client.pem", "--tls-key",
                  *dir_ + "/client.key", "--timeout", "5"});
  EXPECT_NE(cli.exit_code, 0);
  EXPECT_THAT(cli.err, HasSubstr("UNAUTHENTICATED"));
}

TEST_F(SecureCluster, MtlsRejectsClientsWithoutACertificateOrFromAnotherCa) {
  // Handshake failures surface as UNAVAILABLE: no call reaches a handler.
  const grpc::Status no_cert = List(Client("cluster-ca", "", "the-right-token").get());
  EXPECT_EQ(no_cert.error_code(), grpc::StatusCode::UNAVAILABLE) << no_cert.error_message();
  const grpc::Status intruder = List(Client("cluster-ca", "intruder", "the-right-token").get());
  EXPECT_EQ(intruder.error_code(), grpc::StatusCode::UNAVAILABLE) << intruder.error_message();
  // A plaintext client gets nowhere either.
  const grpc::Status plain = List(Client("", "", "the-right-token").get());
  EXPECT_NE(plain.error_code(), grpc::StatusCode::OK);
  // A client that does not trust the cluster CA refuses the server.
  const grpc::Status untrusted = List(Client("other-ca", "client", "the-right-token").get());
  EXPECT_EQ(untrusted.error_code(), grpc::StatusCode::UNAVAILABLE);
  // An intruder cannot open a worker session either (same checks on every RPC).
  TransportOptions o;
  o.tls_ca = *dir_ + "/cluster-ca.pem";
  o.tls_cert = *dir_ + "/intruder.pem";
  o.tls_key = *dir_ + "/intruder.key";
  ASSERT_TRUE(ResolveTransport(&o, false).ok());
  o.token = "the-right-token";
  auto hub = v1::WorkerHub::NewStub(ChannelFor(*address_, o));
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  auto session = hub->Session(&context);
  v1::WorkerMessage hello;
  hello.mutable_hello()->set_name("intruder");
  hello.mutable_hello()->set_threads(1);
  session->Write(hello);
  v1::CoordinatorMessage reply;
  EXPECT_FALSE(session->Read(&reply));
  EXPECT_FALSE(session->Finish().ok());
}

TEST_F(SecureCluster, OversizedRequestsAreResourceExhausted) {
  auto stub = Client("cluster-ca", "client", "the-right-token");
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  v1::SubmitJobRequest request;
  request.mutable_spec()->set_name(std::string(2 << 20, 'x'));  // 2 MiB > --max-message-mb 1
  v1::SubmitJobResponse response;
  const grpc::Status s = stub->SubmitJob(&context, request, &response);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << s.error_message();
  EXPECT_TRUE(List(stub.get()).ok());  // still serving
}

TEST_F(SecureCluster, UnderMtlsRenamingShedsNoQuarantine) {
  // A second worker with the same certificate under another name is the
  // same identity: quarantining one quarantines both (issue 27: renaming
  // evaded quarantine when the identity was name@host).
  const std::vector<std::string> secure = {
      "--tls-cert",    *dir_ + "/node.pem",       "--tls-key", *dir_ + "/node.key",
      "--tls-ca",      *dir_ + "/cluster-ca.pem", "--mtls",    "--auth-token-file",
      *dir_ + "/token"};
  std::vector<std::string> argv = {BinDir() + "/rpgpe-worker",
                                   "--coordinator",
                                   *address_,
                                   "--threads",
                                   "1",
                                   "--name",
                                   "renamed"};
  argv.insert(argv.end(), secure.begin(), secure.end());
  std::unique_ptr<ChildProcess> renamed = ChildProcess::Start(argv, *dir_ + "/renamed.log");
  auto stub = Client("cluster-ca", "client", "the-right-token");
  v1::ListWorkersResponse workers;
  for (int i = 0; i < 200; ++i) {
    ASSERT_TRUE(List(stub.get(), &workers).ok());
    if (workers.workers_size() == 2) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(workers.workers_size(), 2) << ReadFile(*dir_ + "/renamed.log");
  EXPECT_NE(workers.workers(0).name(), workers.workers(1).name());
  EXPECT_EQ(workers.workers(0).identity(), workers.workers(1).identity());
  v1::QuarantineWorkerRequest request;
  request.set_worker(workers.workers(0).worker_id());
  v1::QuarantineWorkerResponse response;
  {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    ASSERT_TRUE(stub->QuarantineWorker(&context, request, &response).ok());
  }
  ASSERT_TRUE(List(stub.get(), &workers).ok());
  ASSERT_EQ(workers.workers_size(), 2);
  EXPECT_TRUE(workers.workers(0).quarantined());
  EXPECT_TRUE(workers.workers(1).quarantined()) << "the renamed worker shares the certificate";
  v1::ReleaseWorkerRequest release;
  release.set_identity(response.identity());
  v1::ReleaseWorkerResponse released;
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  EXPECT_TRUE(stub->ReleaseWorker(&context, release, &released).ok());
  renamed.reset();  // stops it
}

TEST(ListenPolicy, NonLoopbackNeedsTlsOrInsecureAndATokenNeedsTls) {
  // These exit before binding anything.
  const std::string dir = MakeTempDir("rpgpe-listen");
  const CommandResult open =
      RunCommand({BinDir() + "/rpgpe-coordinator", "--listen", "0.0.0.0:0", "--db", dir + "/a.db"});
  EXPECT_EQ(open.exit_code, 2);
  EXPECT_THAT(open.err, HasSubstr("--listen"));
  EXPECT_THAT(open.err, HasSubstr("--insecure"));
  std::ofstream(dir + "/token") << "t0ken\n";
  // A worker does not send its token to a non-loopback coordinator in
  // plaintext, and neither does the CLI.
  const CommandResult token_only =
      RunCommand({BinDir() + "/rpgpe-worker", "--coordinator", "10.1.2.3:50051",
                  "--auth-token-file", dir + "/token"});
  EXPECT_EQ(token_only.exit_code, 2);
  EXPECT_THAT(token_only.err, HasSubstr("needs TLS"));
  const CommandResult cli_token =
      RunCommand({BinDir() + "/rpgpe", "list", "--coordinator", "10.1.2.3:50051",
                  "--auth-token-file", dir + "/token"});
  EXPECT_EQ(cli_token.exit_code, 2);
  EXPECT_THAT(cli_token.err, HasSubstr("needs TLS"));
  const CommandResult half =
      RunCommand({BinDir() + "/rpgpe-coordinator", "--tls-cert", dir + "/token"});
  EXPECT_EQ(half.exit_code, 2);
  EXPECT_THAT(half.err, HasSubstr("--tls-key"));
  const CommandResult not_pem = RunCommand(
      {BinDir() + "/rpgpe-coordinator", "--tls-cert", dir + "/token", "--tls-key", dir + "/token"});
  EXPECT_EQ(not_pem.exit_code, 2);
  EXPECT_THAT(not_pem.err, HasSubstr("not PEM"));
  const CommandResult mtls = RunCommand({BinDir() + "/rpgpe-worker", "--mtls"});
  EXPECT_EQ(mtls.exit_code, 2);
  EXPECT_THAT(mtls.err, HasSubstr("--mtls"));
}

TEST(Transport, ConstantTimeEqualsIsEquality) {
  EXPECT_TRUE(ConstantTimeEquals("abc", "abc"));
  EXPECT_FALSE(ConstantTimeEquals("abd", "abc"));
  EXPECT_FALSE(ConstantTimeEquals("ab", "abc"));
  EXPECT_FALSE(ConstantTimeEquals("abcd", "abc"));
  EXPECT_FALSE(ConstantTimeEquals("", "abc"));
  EXPECT_TRUE(ConstantTimeEquals("", ""));
  EXPECT_FALSE(ConstantTimeEquals("a", ""));
}

TEST(Transport, LoopbackHosts) {
  EXPECT_TRUE(IsLoopbackHost("127.0.0.1:5"));
  EXPECT_TRUE(IsLoopbackHost("127.3.4.5:0"));
  EXPECT_TRUE(IsLoopbackHost("localhost:80"));
  EXPECT_TRUE(IsLoopbackHost("[::1]:50051"));
  EXPECT_FALSE(IsLoopbackHost("0.0.0.0:50051"));
  EXPECT_FALSE(IsLoopbackHost("[::]:50051"));
  EXPECT_FALSE(IsLoopbackHost("10.0.0.1:1"));
  EXPECT_FALSE(IsLoopbackHost("128.0.0.1:1"));
  // Names are not addresses: 127.example.com is somebody's host.
  EXPECT_FALSE(IsLoopbackHost("127.example.com:80"));
  EXPECT_FALSE(IsLoopbackHost("127.0.0.1.example.com:80"));
  EXPECT_FALSE(IsLoopbackHost("127.:80"));
  EXPECT_TRUE(IsLoopbackHost("127.255.255.254:80"));
}

TEST(Transport, HostPortValidation) {
  EXPECT_TRUE(ValidateHostPort("--coordinator", "127.0.0.1:50051").ok());
  EXPECT_TRUE(ValidateHostPort("--coordinator", "[::1]:1").ok());
  for (const std::string bad : {"", "127.0.0.1", ":50051", "127.0.0.1:", "127.0.0.1:0",
                                "127.0.0.1:99999", "127.0.0.1:abc", "host:-1"}) {
    const absl::Status s = ValidateHostPort("--coordinator", bad);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(s.message(), HasSubstr("--coordinator")) << bad;
  }
}

TEST(Cli, MalformedCoordinatorAddressesAreUsageErrorsAtOnce) {
  for (const std::string bad : {"", "127.0.0.1", "127.0.0.1:0"}) {
    const auto start = std::chrono::steady_clock::now();
    const CommandResult r = RunCommand({BinDir() + "/rpgpe", "list", "--coordinator", bad});
    EXPECT_EQ(r.exit_code, 2) << bad << ": " << r.err;
    EXPECT_THAT(r.err, HasSubstr("must be HOST:PORT")) << bad;
    EXPECT_LT(std::chrono::steady_clock::now() - start, std::chrono::seconds(5)) << bad;
  }
}

TEST(HealthPort, ServesHealthInPlaintextWhileTheMainPortNeedsAToken) {
  const std::string dir = MakeTempDir("rpgpe-health");
  std::ofstream(dir + "/token") << "t0ken\n";
  const int health_port = FreeLoopbackPort();
  auto coordinator = ChildProcess::Start(
      {BinDir() + "/rpgpe-coordinator", "--listen", "127.0.0.1:0", "--db", dir + "/h.db",
       "--port-file", dir + "/port", "--auth-token-file", dir + "/token", "--health-listen",
       "127.0.0.1:" + std::to_string(health_port)},
      dir + "/coordinator.log");
  ASSERT_GT(WaitForPortFile(dir + "/port", 20000), 0) << ReadFile(dir + "/coordinator.log");
  auto channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(health_port),
                                     grpc::InsecureChannelCredentials());
  EXPECT_EQ(HealthStatus("127.0.0.1:" + std::to_string(health_port)), 1);  // SERVING
  // Nothing else is served there.
  auto other = v1::Coordinator::NewStub(channel);
  grpc::ClientContext c2;
  c2.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
  v1::ListJobsResponse jobs;
  EXPECT_EQ(other->ListJobs(&c2, v1::ListJobsRequest(), &jobs).error_code(),
            grpc::StatusCode::UNIMPLEMENTED);
}

}  // namespace
}  // namespace rpgpe
