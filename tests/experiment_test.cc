// `rpgpe experiment`: statistics and verdicts (unit), and the whole pipeline
// end to end with few runs through a real coordinator and two workers: CSV
// columns and row counts, PNGs written by gnuplot, summary rows and
// verdicts, and the same CSVs in-process (--local). The paper's orderings
// are not asserted here (EXPERIMENTS.md reports them from full runs).
#include "client/experiment.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "tests/support/process.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::RunCommand;
using ::testing::HasSubstr;
using ::testing::StartsWith;

TEST(Summarize, MeanAndStandardErrorOfTheMean) {
  // 1..5: mean 3, sample sd sqrt(2.5), se sqrt(2.5 / 5) = sqrt(0.5).
  const MeanSe m = Summarize({1, 2, 3, 4, 5});
  EXPECT_EQ(m.n, 5);
  EXPECT_DOUBLE_EQ(m.mean, 3.0);
  EXPECT_DOUBLE_EQ(m.se, std::sqrt(0.5));
  EXPECT_EQ(Summarize({7}).se, 0.0);
  EXPECT_EQ(Summarize({}).n, 0);
}

TEST(PairedVerdict, TwoStandardErrorsDecide) {
  // Differences {1, 3}: mean 2, se 1 -> exactly 2 se is not beyond it.
  EXPECT_THAT(PairedVerdict({1, 3}, {0, 0}), StartsWith("inconclusive"));
  // {2, 2.2, 1.8}: mean 2, se 0.1155 -> reproduced; mirrored -> opposite.
  EXPECT_EQ(PairedVerdict({2, 2.2, 1.8}, {0, 0, 0}), "reproduced");
  EXPECT_EQ(PairedVerdict({0, 0, 0}, {2, 2.2, 1.8}), "not reproduced (the opposite holds)");
  EXPECT_EQ(PairedVerdict({1, 1}, {1, 1}), "not reproduced (no difference)");
  EXPECT_EQ(PairedVerdict({2, 3}, {1, 2}), "reproduced");  // constant positive difference
  EXPECT_THAT(PairedVerdict({1}, {0}), StartsWith("inconclusive"));
}

using ::rpgpe::testing::ReadFile;

std::vector<std::string> Lines(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  std::string line;
  while (std::getline(in, line)) lines.push_back(line);
  return lines;
}

struct Expected {
  std::string name;
  size_t rows;  // data rows of NAME.csv
  std::vector<std::string> pngs;
  std::vector<std::string> summary_rows;  // must appear in summary.md
};

TEST(ExperimentPipeline, AllThroughTheCoordinatorWithTwoWorkersThenLocalGivesTheSameData) {
  const std::string dir = MakeTempDir("rpgpe-exp");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1);
  cluster.StartWorker(1);
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));

  constexpr int kRuns = 2;
  const CommandResult remote =
      RunCommand({BinDir() + "/rpgpe", "experiment", "all", "--runs", std::to_string(kRuns),
                  "--out", dir + "/remote", "--coordinator", cluster.address()});
  ASSERT_EQ(remote.exit_code, 0) << remote.err;
  EXPECT_THAT(remote.err, HasSubstr("jobs done"));  // progress was shown

  const std::vector<Expected> expected = {
      {"trajectories", 4 * 3 * kRuns * (20 + 1), {"trajectories.png"}, {"| R-PGPE_OB |"}},
      {"one-step",
       4 * 3 * kRuns * (1 + 1),
       {"one-step.png", "one-step-arrows.png"},
       {"| (-1.6, 0.5) | PGPE |", "| (-0.1, 0.5) | R-PGPE_OB |"}},
      {"lq", 6 * kRuns * (50 + 1), {"lq.png"}, {"| PGPE |", "| R-PGPE_OB (exact grad V) |"}},
      {"mountain-car",
       6 * kRuns * (50 + 1),
       {"mountain-car.png"},
       {"| PGPE_OB |", "| R-PGPE (exact grad V) |"}},
      {"brush",
       3 * kRuns * (50 + 1),
       {"brush.png", "brush-strokes.png", "brush-stroke.png", "brush-trajectory.png",
        "brush-composite.png"},
       {"| PGPE_OB |", "| R-PGPE_OB |"}},
  };
  const std::string summary = ReadFile(dir + "/remote/summary.md");
  for (const Expected& e : expected) {
    SCOPED_TRACE(e.name);
    const std::string csv_path = dir + "/remote/" + e.name + "/" + e.name + ".csv";
    const std::vector<std::string> lines = Lines(ReadFile(csv_path));
    ASSERT_FALSE(lines.empty()) << csv_path;
    EXPECT_EQ(lines[0], kCsvHeader);
    EXPECT_EQ(lines.size() - 1, e.rows);
    for (const std::string& png : e.pngs) {
      const std::string bytes = ReadFile(dir + "/remote/" + e.name + "/" + png);
      EXPECT_THAT(bytes, StartsWith("\x89PNG\r\n\x1a\n")) << png;
      EXPECT_GT(bytes.size(), 5000u) << png;  // a drawn figure, not an empty canvas
      EXPECT_THAT(summary, HasSubstr(e.name + "/" + png));
    }
    for (const std::string& row : e.summary_rows) EXPECT_THAT(summary, HasSubstr(row));
  }
  // Every claim row carries a verdict.
  int claims = 0;
  for (const std::string& line : Lines(summary)) {
    if (line.find("paired runs)") == std::string::npos) continue;
    ++claims;
    EXPECT_TRUE(line.find("| reproduced |") != std::string::npos ||
                line.find("| not reproduced") != std::string::npos ||
                line.find("| inconclusive") != std::string::npos ||
                line.find("| no detectable change") != std::string::npos ||
                line.find("| exact form is") != std::string::npos)
        << line;
  }
  EXPECT_EQ(claims, 3 + 12 + 7 + 7 + 2);  // trajectories, one-step, lq, mountain car, brush

  // In-process, the same seeds give the same data, byte for byte.
  const CommandResult local =
      RunCommand({BinDir() + "/rpgpe", "experiment", "all", "--runs", std::to_string(kRuns),
                  "--out", dir + "/local", "--local", "--no-plot"});
  ASSERT_EQ(local.exit_code, 0) << local.err;
  for (const Expected& e : expected) {
    EXPECT_EQ(ReadFile(dir + "/local/" + e.name + "/" + e.name + ".csv"),
              ReadFile(dir + "/remote/" + e.name + "/" + e.name + ".csv"))
        << e.name;
    EXPECT_FALSE(std::filesystem::exists(dir + "/local/" + e.name + "/" + e.name + ".png"));
    EXPECT_TRUE(std::filesystem::exists(dir + "/local/" + e.name + "/" + e.name + ".gp"));
  }
}

TEST(ExperimentCommand, BadNamesAndFlagsExitTwoNamingThem) {
  const CommandResult unknown = RunCommand({BinDir() + "/rpgpe", "experiment", "fig9", "--local",
                                            "--out", MakeTempDir("rpgpe-exp-bad")});
  EXPECT_EQ(unknown.exit_code, 2);
  EXPECT_THAT(unknown.err, HasSubstr("fig9"));
  EXPECT_THAT(unknown.err, HasSubstr("mountain-car"));
  const CommandResult runs =
      RunCommand({BinDir() + "/rpgpe", "experiment", "lq", "--local", "--runs", "0"});
  EXPECT_EQ(runs.exit_code, 2);
  EXPECT_THAT(runs.err, HasSubstr("--runs"));
  const CommandResult both = RunCommand(
      {BinDir() + "/rpgpe", "experiment", "lq", "--local", "--coordinator", "127.0.0.1:1"});
  EXPECT_EQ(both.exit_code, 2);
}

}  // namespace
}  // namespace rpgpe
