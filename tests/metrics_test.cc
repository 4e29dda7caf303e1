// The metrics library (daemon/metrics.h): the exact text of the exposition
// format 0.0.4 for a small registry, histogram bucket arithmetic, value and
// label formatting; the /metrics listener (daemon/metrics_http.h) scraped with
// a real HTTP client (cpp-httplib's) on loopback, its token check and its
// listen rule; the JSON log formatter (daemon/daemon.h) on hostile messages.
#include "daemon/metrics.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <spdlog/details/log_msg.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "daemon/daemon.h"
#include "daemon/metrics_http.h"
#include "transport/transport.h"

namespace rpgpe::metrics {
namespace {

using ::testing::HasSubstr;

TEST(FormatValue, IntegersPlainOthersShortestRoundTrip) {
  EXPECT_EQ(FormatValue(0), "0");
  EXPECT_EQ(FormatValue(3), "3");
  EXPECT_EQ(FormatValue(-7), "-7");
  EXPECT_EQ(FormatValue(100000), "100000");
  EXPECT_EQ(FormatValue(9007199254740991.0), "9007199254740991");  // 2^53 - 1
  EXPECT_EQ(FormatValue(0.1), "0.1");
  EXPECT_EQ(FormatValue(0.005), "0.005");
  EXPECT_EQ(FormatValue(2.5), "2.5");
  EXPECT_EQ(FormatValue(1e-5), "1e-05");
  EXPECT_EQ(FormatValue(1e300), "1e+300");
  EXPECT_EQ(FormatValue(std::numeric_limits<double>::infinity()), "+Inf");
  EXPECT_EQ(FormatValue(-std::numeric_limits<double>::infinity()), "-Inf");
  EXPECT_EQ(FormatValue(std::nan("")), "NaN");
  // Shortest round trip: reading the text back gives the same double.
  for (double v : {0.1 + 0.2, 1.0 / 3.0, 6.02214076e23, 5e-324}) {
    EXPECT_EQ(std::strtod(FormatValue(v).c_str(), nullptr), v) << FormatValue(v);
  }
}

TEST(Escaping, LabelValuesAndHelp) {
  EXPECT_EQ(EscapeLabelValue(R"(a"b\c)"
                             "\n"),
            R"(a\"b\\c\n)");
  // HELP keeps quotes (only backslash and newline are escaped there).
  EXPECT_EQ(EscapeHelp("say \"hi\"\\\nnext"), R"(say "hi"\\\nnext)");
}

TEST(Histogram, BucketsAreUpperInclusiveAndCumulative) {
  Histogram h({1, 2, 4});
  // (-inf, 1]: -3, 0, 1   (1, 2]: 1.5, 2   (2, 4]: 3   (4, +inf): 4.5, 100
  for (double v : {-3.0, 0.0, 1.0, 1.5, 2.0, 3.0, 4.5, 100.0}) h.Observe(v);
  h.Observe(std::nan(""));  // ignored
  const Histogram::Snapshot s = h.Read();
  EXPECT_EQ(s.upper_bounds, (std::vector<double>{1, 2, 4}));
  EXPECT_EQ(s.cumulative, (std::vector<uint64_t>{3, 5, 6, 8}));
  EXPECT_EQ(s.count, 8u);
  // Exact in binary floating point: every term and partial sum is a small
  // multiple of 0.5.
  EXPECT_EQ(s.sum, -3.0 + 0.0 + 1.0 + 1.5 + 2.0 + 3.0 + 4.5 + 100.0);
  // +Inf observations land in the last bucket.
  h.Observe(std::numeric_limits<double>::infinity());
  EXPECT_EQ(h.Read().cumulative.back(), 9u);
}

TEST(Histogram, ExponentialBounds) {
  EXPECT_EQ(Histogram::ExponentialBounds(0.25, 2, 4), (std::vector<double>{0.25, 0.5, 1, 2}));
  EXPECT_EQ(Histogram::ExponentialBounds(1, 10, 1), (std::vector<double>{1}));
}

TEST(Histogram, ConcurrentObservationsAreAllCounted) {
  Histogram h({0.5});
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&h, t] {
      for (int i = 0; i < 10000; ++i) h.Observe(t % 2 == 0 ? 0.25 : 1.0);
    });
  }
  for (std::thread& t : threads) t.join();
  const Histogram::Snapshot s = h.Read();
  EXPECT_EQ(s.count, 40000u);
  EXPECT_EQ(s.cumulative, (std::vector<uint64_t>{20000, 40000}));
  EXPECT_EQ(s.sum, 20000 * 0.25 + 20000 * 1.0);  // exact: multiples of 0.25 below 2^53
}

TEST(Counter, IgnoresNegativeAndNaNIncrements) {
  Counter c;
  c.Increment();
  c.Increment(2.5);
  c.Increment(-1);
  c.Increment(std::nan(""));
  EXPECT_EQ(c.Value(), 3.5);
}

TEST(Registry, RendersTheExactTextFormat) {
  Registry r;
  Counter iterations;
  Counter train, test;
  Gauge workers;
  Histogram latency({0.1, 1});
  r.Add("rpgpe_iterations_total", "Iterations published.", &iterations);
  r.Add("rpgpe_rollouts_total", "Rollouts by kind.", &train, {{"kind", "train"}});
  r.Add("rpgpe_rollouts_total", "Rollouts by kind.", &test, {{"kind", "test"}});
  r.Add("rpgpe_workers", "Live workers.", &workers);
  r.Add("rpgpe_dispatch_seconds", "Round trip\nof a \\chunk.", &latency);
  r.AddCallback("rpgpe_jobs", "Jobs by state.", Type::kGauge, [] {
    return std::vector<Sample>{{{{"state", "running"}}, 2}, {{{"state", "we\"ird\n"}}, 0}};
  });
  iterations.Increment(3);
  train.Increment(30);
  test.Increment(100);
  workers.Set(1);
  latency.Observe(0.0625);  // dyadic values: the sum is exact
  latency.Observe(0.5);
  latency.Observe(0.5);
  latency.Observe(7);
  EXPECT_EQ(r.Render(),
            "# HELP rpgpe_iterations_total Iterations published.\n"
            "# TYPE rpgpe_iterations_total counter\n"
            "rpgpe_iterations_total 3\n"
            "# HELP rpgpe_rollouts_total Rollouts by kind.\n"
            "# TYPE rpgpe_rollouts_total counter\n"
            "rpgpe_rollouts_total{kind=\"train\"} 30\n"
            "rpgpe_rollouts_total{kind=\"test\"} 100\n"
            "# HELP rpgpe_workers Live workers.\n"
            "# TYPE rpgpe_workers gauge\n"
            "rpgpe_workers 1\n"
            "# HELP rpgpe_dispatch_seconds Round trip\\nof a \\\\chunk.\n"
            "# TYPE rpgpe_dispatch_seconds histogram\n"
            "rpgpe_dispatch_seconds_bucket{le=\"0.1\"} 1\n"
            "rpgpe_dispatch_seconds_bucket{le=\"1\"} 3\n"
            "rpgpe_dispatch_seconds_bucket{le=\"+Inf\"} 4\n"
            "rpgpe_dispatch_seconds_sum 8.0625\n"
            "rpgpe_dispatch_seconds_count 4\n"
            "# HELP rpgpe_jobs Jobs by state.\n"
            "# TYPE rpgpe_jobs gauge\n"
            "rpgpe_jobs{state=\"running\"} 2\n"
            "rpgpe_jobs{state=\"we\\\"ird\\n\"} 0\n");
}

TEST(Registry, HistogramLabelsComeBeforeLe) {
  Registry r;
  Histogram h({1});
  r.Add("x_seconds", "X.", &h, {{"worker", "a"}});
  h.Observe(2);
  EXPECT_EQ(r.Render(),
            "# HELP x_seconds X.\n"
            "# TYPE x_seconds histogram\n"
            "x_seconds_bucket{worker=\"a\",le=\"1\"} 0\n"
            "x_seconds_bucket{worker=\"a\",le=\"+Inf\"} 1\n"
            "x_seconds_sum{worker=\"a\"} 2\n"
            "x_seconds_count{worker=\"a\"} 1\n");
}

TEST(RegistryDeathTest, InvalidNamesAbortAtRegistration) {
  Counter c;
  EXPECT_DEATH(
      {
        Registry r;
        r.Add("9starts_with_a_digit", "h", &c);
      },
      "invalid metric name");
  EXPECT_DEATH(
      {
        Registry r;
        r.Add("ok", "h", &c, {{"bad-label", "v"}});
      },
      "invalid label name");
  EXPECT_DEATH(
      {
        Registry r;
        Gauge g;
        r.Add("same", "h", &c);
        r.Add("same", "h", &g);
      },
      "registered twice");
  EXPECT_DEATH({ Histogram h({2, 1}); }, "strictly increasing");
}

// ------------------------------------------------------------ /metrics over HTTP

TEST(MetricsServer, ServesTheRegistryToARealHttpClient) {
  Registry r;
  Counter c;
  r.Add("rpgpe_test_total", "A test counter.", &c);
  c.Increment(41);
  TransportOptions transport;
  absl::StatusOr<std::unique_ptr<MetricsServer>> server =
      MetricsServer::Start("127.0.0.1:0", transport, &r);
  ASSERT_TRUE(server.ok()) << server.status();
  ASSERT_GT((*server)->port(), 0);
  httplib::Client client("127.0.0.1", (*server)->port());
  c.Increment();
  httplib::Result result = client.Get("/metrics");
  ASSERT_TRUE(result) << httplib::to_string(result.error());
  EXPECT_EQ(result->status, 200);
  EXPECT_EQ(result->get_header_value("Content-Type"), "text/plain; version=0.0.4; charset=utf-8");
  EXPECT_EQ(result->body,
            "# HELP rpgpe_test_total A test counter.\n"
            "# TYPE rpgpe_test_total counter\n"
            "rpgpe_test_total 42\n");
  httplib::Result other = client.Get("/");
  ASSERT_TRUE(other);
  EXPECT_EQ(other->status, 404);
  (*server)->Stop();
  (*server)->Stop();  // idempotent
  EXPECT_FALSE(httplib::Client("127.0.0.1", (*server)->port()).Get("/metrics"));
}

TEST(MetricsServer, WithATokenAScrapeNeedsIt) {
  Registry r;
  TransportOptions transport;
  transport.token = "s3cret";
  absl::StatusOr<std::unique_ptr<MetricsServer>> server =
      MetricsServer::Start("127.0.0.1:0", transport, &r);
  ASSERT_TRUE(server.ok()) << server.status();
  httplib::Client client("127.0.0.1", (*server)->port());
  httplib::Result none = client.Get("/metrics");
  ASSERT_TRUE(none);
  EXPECT_EQ(none->status, 401);
  httplib::Result wrong = client.Get("/metrics", {{"Authorization", "Bearer s3cres"}});
  ASSERT_TRUE(wrong);
  EXPECT_EQ(wrong->status, 401);
  httplib::Result right = client.Get("/metrics", {{"Authorization", "Bearer s3cret"}});
  ASSERT_TRUE(right);
  EXPECT_EQ(right->status, 200);
}

TEST(MetricsServer, StopRightAfterStartReturns) {
  Registry r;
  for (int i = 0; i < 20; ++i) {
    absl::StatusOr<std::unique_ptr<MetricsServer>> server =
        MetricsServer::Start("127.0.0.1:0", TransportOptions{}, &r);
    ASSERT_TRUE(server.ok()) << server.status();
  }  // each destructor stops its server
}

TEST(MetricsServer, ABusyPortIsUnavailableNamingTheFlag) {
  Registry r;
  absl::StatusOr<std::unique_ptr<MetricsServer>> first =
      MetricsServer::Start("127.0.0.1:0", TransportOptions{}, &r);
  ASSERT_TRUE(first.ok());
  absl::StatusOr<std::unique_ptr<MetricsServer>> second =
      MetricsServer::Start("127.0.0.1:" + std::to_string((*first)->port()), TransportOptions{}, &r);
  ASSERT_FALSE(second.ok());
  EXPECT_EQ(second.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(second.status().message()), HasSubstr("--metrics-listen"));
}

// A CA and a certificate it signs (SAN 127.0.0.1), made with openssl in
// `dir`, for the HTTPS listener; a second CA's certificate as an intruder.
bool MakePki(const std::string& dir) {
  const std::string script = "set -e; cd '" + dir + R"(';
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:prime256v1 -out "$1" 2>/dev/null; }
ca() { key "$1.key"; openssl req -x509 -new -key "$1.key" -out "$1.pem" -days 2 -subj "/CN=$1" 2>/dev/null; }
leaf() {
  key "$2.key"
  openssl req -new -key "$2.key" -out "$2.csr" -subj "/CN=$2" 2>/dev/null
  printf 'subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\nbasicConstraints=CA:FALSE\n' > "$2.ext"
  openssl x509 -req -in "$2.csr" -CA "$1.pem" -CAkey "$1.key" -CAcreateserial -out "$2.pem" -days 2 -extfile "$2.ext" 2>/dev/null
}
ca ca; leaf ca node; leaf ca client; ca other; leaf other intruder)";
  std::filesystem::create_directories(dir);
  std::ofstream(dir + "/pki.sh") << script;
  return std::system(("/bin/sh '" + dir + "/pki.sh'").c_str()) == 0;
}

TEST(MetricsServer, UnderMtlsItServesHttpsToClientsOfTheClusterCaOnly) {
  const std::string dir =
      (std::filesystem::temp_directory_path() / "rpgpe_metrics_test_pki").string();
  std::filesystem::remove_all(dir);
  ASSERT_TRUE(MakePki(dir));
  Registry r;
  Counter c;
  r.Add("rpgpe_test_total", "A test counter.", &c);
  TransportOptions tls;
  tls.tls_cert = dir + "/node.pem";
  tls.tls_key = dir + "/node.key";
  tls.tls_ca = dir + "/ca.pem";
  tls.mtls = true;
  tls.tls_cert_pem = "read by ResolveTransport";  // tls_server()
  absl::StatusOr<std::unique_ptr<MetricsServer>> server =
      MetricsServer::Start("127.0.0.1:0", tls, &r);
  ASSERT_TRUE(server.ok()) << server.status();
  EXPECT_TRUE((*server)->tls());
  const int port = (*server)->port();
  {
    httplib::SSLClient client("127.0.0.1", port, dir + "/client.pem", dir + "/client.key");
    client.set_ca_cert_path((dir + "/ca.pem").c_str());
    client.enable_server_certificate_verification(true);
    httplib::Result result = client.Get("/metrics");
    ASSERT_TRUE(result) << httplib::to_string(result.error());
    EXPECT_EQ(result->status, 200);
    EXPECT_THAT(result->body, HasSubstr("rpgpe_test_total 0\n"));
  }
  {
    httplib::SSLClient no_certificate("127.0.0.1", port);
    no_certificate.set_ca_cert_path((dir + "/ca.pem").c_str());
    EXPECT_FALSE(no_certificate.Get("/metrics"));
  }
  {
    httplib::SSLClient intruder("127.0.0.1", port, dir + "/intruder.pem", dir + "/intruder.key");
    intruder.set_ca_cert_path((dir + "/ca.pem").c_str());
    EXPECT_FALSE(intruder.Get("/metrics"));
  }
  EXPECT_FALSE(httplib::Client("127.0.0.1", port).Get("/metrics"));  // plaintext
}

TEST(MetricsServer, AKeyThatDoesNotLoadIsUnavailableNamingTheFlag) {
  TransportOptions tls;
  tls.tls_cert = "/nonexistent/node.pem";
  tls.tls_key = "/nonexistent/node.key";
  tls.tls_cert_pem = "x";
  Registry r;
  absl::StatusOr<std::unique_ptr<MetricsServer>> server =
      MetricsServer::Start("127.0.0.1:0", tls, &r);
  ASSERT_FALSE(server.ok());
  EXPECT_EQ(server.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(server.status().message()), HasSubstr("--metrics-listen"));
}

TEST(CheckMetricsListen, LoopbackOnlyUnlessTlsOrInsecure) {
  TransportOptions plain;
  EXPECT_TRUE(CheckMetricsListen("127.0.0.1:0", plain).ok());
  EXPECT_TRUE(CheckMetricsListen("127.1.2.3:9100", plain).ok());
  EXPECT_TRUE(CheckMetricsListen("localhost:9100", plain).ok());
  EXPECT_TRUE(CheckMetricsListen("[::1]:9100", plain).ok());
  const absl::Status refused = CheckMetricsListen("0.0.0.0:9100", plain);
  EXPECT_EQ(refused.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(refused.message()),
              HasSubstr("--metrics-listen: 0.0.0.0:9100 is not a loopback"));
  TransportOptions insecure;
  insecure.insecure = true;
  EXPECT_TRUE(CheckMetricsListen("0.0.0.0:9100", insecure).ok());
  TransportOptions tls;
  tls.tls_cert_pem = "pem";  // what ResolveTransport fills in from --tls-cert
  EXPECT_TRUE(CheckMetricsListen("0.0.0.0:9100", tls).ok());
  TransportOptions token_only;
  token_only.token = "t";
  token_only.insecure = true;
  EXPECT_EQ(CheckMetricsListen("0.0.0.0:9100", token_only).code(),
            absl::StatusCode::kFailedPrecondition);
  for (const char* bad : {"", "127.0.0.1", "127.0.0.1:", ":9100", "127.0.0.1:65536", "127.0.0.1:-1",
                          "127.0.0.1:http"}) {
    const absl::Status s = CheckMetricsListen(bad, plain);
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(std::string(s.message()), HasSubstr("--metrics-listen: must be HOST:PORT")) << bad;
  }
}

// ------------------------------------------------------------ --log-format json

std::string FormatJson(const std::string& message, spdlog::level::level_enum level) {
  std::unique_ptr<spdlog::formatter> formatter = NewJsonLogFormatter("coordinator");
  spdlog::details::log_msg msg("", level, spdlog::string_view_t(message.data(), message.size()));
  spdlog::memory_buf_t out;
  formatter->format(msg, out);
  return std::string(out.data(), out.size());
}

TEST(JsonLogFormat, EveryMessageIsOneParsableObject) {
  const std::string hostile =
      "worker \"w1\" said: a\\b\nnext line\r\t\x01 end \xc3\xa9 {\"json\":1}";
  const std::string line = FormatJson(hostile, spdlog::level::warn);
  ASSERT_FALSE(line.empty());
  EXPECT_EQ(line.back(), '\n');
  // One line: the newline in the message is escaped.
  EXPECT_EQ(line.find('\n'), line.size() - 1);
  const nlohmann::json parsed = nlohmann::json::parse(line);
  EXPECT_EQ(parsed.at("message").get<std::string>(), hostile);
  EXPECT_EQ(parsed.at("level").get<std::string>(), "warning");
  EXPECT_EQ(parsed.at("daemon").get<std::string>(), "coordinator");
  EXPECT_GT(parsed.at("pid").get<int64_t>(), 0);
  // ISO 8601 with milliseconds and the UTC offset.
  EXPECT_THAT(
      parsed.at("time").get<std::string>(),
      ::testing::MatchesRegex(
          "[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}\\.[0-9]{3}[+-][0-9]{2}:[0-9]{2}"));
  EXPECT_THAT(line, HasSubstr(R"(\u0001)"));
  EXPECT_EQ(nlohmann::json::parse(FormatJson("", spdlog::level::info)).at("message"), "");
}

// A JSON parser may refuse ill-formed UTF-8 (nlohmann does): each such byte
// becomes U+FFFD, well-formed sequences stay as they are.
TEST(JsonLogFormat, IllFormedUtf8BecomesTheReplacementCharacter) {
  const std::string message =
      "stray \x80, overlong \xc0\xaf, cut \xe2\x82, surrogate \xed\xa0\x80, fine "
      "\xe2\x82\xac\xf0\x9f\x98\x80";
  const nlohmann::json parsed = nlohmann::json::parse(FormatJson(message, spdlog::level::info));
  EXPECT_EQ(parsed.at("message").get<std::string>(),
            "stray \xef\xbf\xbd, overlong \xef\xbf\xbd\xef\xbf\xbd, cut \xef\xbf\xbd\xef\xbf\xbd, "
            "surrogate \xef\xbf\xbd\xef\xbf\xbd\xef\xbf\xbd, fine \xe2\x82\xac\xf0\x9f\x98\x80");
}

}  // namespace
}  // namespace rpgpe::metrics
