// Test support for end-to-end tests: the in-process reference run
// (`rpgpe local --trace`) and the bit-for-bit comparison of a coordinator's
// history with it.
#ifndef RPGPE_TESTS_SUPPORT_HISTORY_H_
#define RPGPE_TESTS_SUPPORT_HISTORY_H_

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "rpgpe/v1/rpgpe.pb.h"

namespace rpgpe::testing {

// The paper's mountain-car job (section 4.2) with R-PGPE_OB, as CLI flags.
std::vector<std::string> MountainCarFlags(int iterations, int seed);

// The JSON objects of a JSON-lines file (blank lines skipped).
std::vector<nlohmann::json> ReadJsonLines(const std::string& path);
// The JSON objects among the lines of `text` (lines starting with '{'; a log
// may hold other lines).
std::vector<nlohmann::json> JsonLines(const std::string& text);

// Runs `rpgpe local JOB_FLAGS --trace DIR/local-TAG.trace --output json`
// and returns the trace lines (a test failure if it does not exit 0); with
// `result`, also the result object it printed (type "result": the final
// distribution, test return and best test).
std::vector<nlohmann::json> LocalTrace(const std::vector<std::string>& job_flags,
                                       const std::string& dir, const std::string& tag,
                                       nlohmann::json* result = nullptr);

std::vector<double> Doubles(const google::protobuf::RepeatedField<double>& values);

// Every deterministic field of the coordinator's history equals the local
// trace exactly (EXPECT_EQ on doubles: bit for bit).
void ExpectHistoryEqualsTrace(const std::vector<v1::IterationRecord>& history,
                              const std::vector<nlohmann::json>& trace);

}  // namespace rpgpe::testing

#endif  // RPGPE_TESTS_SUPPORT_HISTORY_H_
