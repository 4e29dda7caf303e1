#include "tests/support/history.h"

#include <gtest/gtest.h>

#include <fstream>
#include <sstream>

#include "tests/support/process.h"

namespace rpgpe::testing {

std::vector<std::string> MountainCarFlags(int iterations, int seed) {
  return {"--env",  "mountain-car",       "--method",  "r-pgpe-ob",    "--samples",
          "10",     "--horizon",          "40",        "--iterations", std::to_string(iterations),
          "--seed", std::to_string(seed), "--lambda0", "1e-6",         "--test-episodes",
          "100"};
}

std::vector<nlohmann::json> ReadJsonLines(const std::string& path) {
  std::vector<nlohmann::json> lines;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty()) lines.push_back(nlohmann::json::parse(line));
  }
  return lines;
}

std::vector<nlohmann::json> JsonLines(const std::string& text) {
  std::vector<nlohmann::json> lines;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line[0] == '{') lines.push_back(nlohmann::json::parse(line));
  }
  return lines;
}

std::vector<nlohmann::json> LocalTrace(const std::vector<std::string>& job_flags,
                                       const std::string& dir, const std::string& tag,
                                       nlohmann::json* result) {
  const std::string trace = dir + "/local-" + tag + ".trace";
  std::vector<std::string> argv = {BinDir() + "/rpgpe", "local"};
  argv.insert(argv.end(), job_flags.begin(), job_flags.end());
  argv.insert(argv.end(), {"--trace", trace, "--output", "json"});
  CommandResult r = RunCommand(argv);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  if (result != nullptr) {
    *result = nlohmann::json();
    for (const nlohmann::json& line : JsonLines(r.out)) {
      if (line.value("type", "") == "result") *result = line;
    }
    EXPECT_FALSE(result->is_null()) << "no result line in: " << r.out;
  }
  return ReadJsonLines(trace);
}

std::vector<double> Doubles(const google::protobuf::RepeatedField<double>& values) {
  return {values.begin(), values.end()};
}

void ExpectHistoryEqualsTrace(const std::vector<v1::IterationRecord>& history,
                              const std::vector<nlohmann::json>& trace) {
  ASSERT_EQ(history.size(), trace.size());
  for (size_t k = 0; k < history.size(); ++k) {
    const v1::IterationRecord& r = history[k];
    const nlohmann::json& t = trace[k];
    SCOPED_TRACE("iteration " + std::to_string(k));
    EXPECT_EQ(r.iteration(), t.at("iteration").get<int64_t>());
    EXPECT_EQ(Doubles(r.eta()), t.at("eta").get<std::vector<double>>());
    EXPECT_EQ(Doubles(r.tau()), t.at("tau").get<std::vector<double>>());
    EXPECT_EQ(Doubles(r.returns()), t.at("returns").get<std::vector<double>>());
    EXPECT_EQ(Doubles(r.direction()), t.at("direction").get<std::vector<double>>());
    EXPECT_EQ(Doubles(r.eta_next()), t.at("eta_next").get<std::vector<double>>());
    EXPECT_EQ(Doubles(r.tau_next()), t.at("tau_next").get<std::vector<double>>());
    EXPECT_EQ(r.lambda(), t.at("lambda").get<double>());
    EXPECT_EQ(r.baseline(), t.at("baseline").get<double>());
    EXPECT_EQ(r.mean_return(), t.at("mean_return").get<double>());
  }
}

}  // namespace rpgpe::testing
