// `rpgpe experiment`: statistics and verdicts (unit), and the whole pipeline
// end to end with few runs through a real coordinator and two workers: CSV
// columns and row counts, PNGs written by gnuplot, summary rows and
// verdicts, and the same CSVs in-process (--local). The paper's orderings
// are not asserted here (EXPERIMENTS.md reports them from full runs).
#include "experiments/experiment.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "common/statistics.h"
#include "tests/support/process.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::PluginPath;
using ::rpgpe::testing::RunCommand;
using ::testing::HasSubstr;
using ::testing::Not;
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

// d = (0.12, 1.12, 2.12, 3.12, 4.12): mean 2.12, sd sqrt(2.5), se sqrt(0.5),
// t = 2.12 / sqrt(0.5) = 2.998, df = 4: p = 0.0400 alone (below 5%), 0.0800
// after Holm with a second such claim (above).
const std::vector<double> kAlmost = {0.12, 1.12, 2.12, 3.12, 4.12};
const std::vector<double> kZeros5 = {0, 0, 0, 0, 0};

TEST(DecideClaims, FewerThanFiveRunsGiveNoVerdictWhateverTheDifference) {
  // The case: a large mean at n = 2 is "too few runs", not reproduced.
  std::vector<ClaimResult> claims = {
      TestClaim("a > b", {1.185, 1.023}, {1.0, 0.838}),
      TestClaim("c > d", {5, 6}, {0, 1}),  // constant difference
      TestClaim("e > f", {1}, {0}),
      TestClaim("g vs h", {1, 2, 3, 4}, {0, 0, 0, 0}, ClaimKind::kComparison)};
  DecideClaims(&claims);
  EXPECT_EQ(claims[0].verdict, "too few runs (n = 2 < 5)");
  EXPECT_EQ(claims[1].verdict, "too few runs (n = 2 < 5)");
  EXPECT_EQ(claims[2].verdict, "too few runs (n = 1 < 5)");
  EXPECT_EQ(claims[3].verdict, "too few runs (n = 4 < 5)");
  for (const ClaimResult& c : claims) EXPECT_TRUE(std::isnan(c.p_holm)) << c.claim;
  // n = 2: one degree of freedom, the interval is mean -+ 12.706 se.
  EXPECT_NEAR(claims[0].mean, 0.185, 1e-12);
  EXPECT_NEAR(claims[0].ci_high - claims[0].mean, 12.706204736 * claims[0].se, 1e-9);
  EXPECT_TRUE(std::isnan(claims[2].p));  // no test at n = 1
  EXPECT_THAT(claims[0].Measured(), HasSubstr("95% CI ["));
  EXPECT_THAT(claims[0].Measured(), HasSubstr("Holm p = n/a"));
  EXPECT_THAT(claims[0].Measured(), HasSubstr("n = 2"));
}

TEST(DecideClaims, ReproducedOppositeAndNotReproducedAtTheFivePercentLevel) {
  std::vector<double> negative(kAlmost.size());
  for (size_t i = 0; i < kAlmost.size(); ++i) negative[i] = -kAlmost[i];
  std::vector<ClaimResult> alone = {TestClaim("a > b", kAlmost, kZeros5)};
  DecideClaims(&alone);
  EXPECT_NEAR(alone[0].p, StudentTTwoSidedP(2.12 / std::sqrt(0.5), 4), 1e-15);
  EXPECT_LT(alone[0].p, 0.05);
  EXPECT_GT(alone[0].p, 0.025);
  EXPECT_EQ(alone[0].p_holm, alone[0].p);  // a family of one is not adjusted
  EXPECT_EQ(alone[0].verdict, "reproduced");
  std::vector<ClaimResult> mirrored = {TestClaim("a > b", negative, kZeros5)};
  DecideClaims(&mirrored);
  EXPECT_EQ(mirrored[0].verdict, "opposite");
  std::vector<ClaimResult> flat = {TestClaim("a > b", {1, 2, 3, 4, 5}, {2, 1, 4, 3, 5})};
  DecideClaims(&flat);  // mean 0
  EXPECT_EQ(flat[0].verdict, "not reproduced");
  EXPECT_EQ(flat[0].p, 1.0);
}

TEST(DecideClaims, HolmAdjustsTheClaimsOfOneExperimentTogether) {
  // Two claims each at p = 0.040: alone each is reproduced, together the
  // smaller is compared with 0.05 / 2 and neither is (adjusted 0.080).
  std::vector<ClaimResult> two = {TestClaim("a > b", kAlmost, kZeros5),
                                  TestClaim("c vs d", kAlmost, kZeros5, ClaimKind::kComparison)};
  DecideClaims(&two);
  EXPECT_DOUBLE_EQ(two[0].p_holm, 2 * two[0].p);
  EXPECT_DOUBLE_EQ(two[1].p_holm, 2 * two[1].p);
  EXPECT_EQ(two[0].verdict, "not reproduced");
  EXPECT_EQ(two[1].verdict, "no detectable change");
  // Two very clear claims beside it (p ~ 1e-9, tied): they take Holm's
  // first two steps (times 3 and 2, the running maximum 3 p), and the claim
  // at 0.040 comes last, multiplied by 1: reproduced.
  std::vector<ClaimResult> three = {TestClaim("clear", {10, 10.1, 9.9, 10.05, 9.95}, kZeros5),
                                    TestClaim("a > b", kAlmost, kZeros5),
                                    TestClaim("exact vs paper", {-10, -10.1, -9.9, -10.05, -9.95},
                                              kZeros5, ClaimKind::kComparison)};
  DecideClaims(&three);
  EXPECT_EQ(three[0].verdict, "reproduced");
  EXPECT_DOUBLE_EQ(three[0].p_holm, 3 * three[0].p);
  EXPECT_EQ(three[2].verdict, "exact form is worse");
  EXPECT_DOUBLE_EQ(three[1].p_holm, three[1].p);  // last step: multiplied by 1
  EXPECT_EQ(three[1].verdict, "reproduced");
}

TEST(DecideClaims, HeadToHeadNamesTheWinnerEitherWay) {
  std::vector<ClaimResult> claims = {
      HeadToHead("field", {10, 10.1, 9.9, 10.05, 9.95}, "paper", kZeros5),
      HeadToHead("field", kZeros5, "paper", {10, 10.1, 9.9, 10.05, 9.95}),
      HeadToHead("A", kAlmost, "B", kZeros5),  // p = 0.040 alone; third of 4 in Holm: x 2
      HeadToHead("C", {1, -1, 1, -1, 0.5}, "D", kZeros5)};  // mean 0.1, p ~ 0.8
  DecideClaims(&claims);
  EXPECT_EQ(claims[0].claim, "field vs paper");
  EXPECT_EQ(claims[0].verdict, "field is better");
  EXPECT_EQ(claims[1].verdict, "paper is better");
  EXPECT_DOUBLE_EQ(claims[2].p_holm, 2 * claims[2].p);
  EXPECT_EQ(claims[2].verdict, "no detectable difference");
  EXPECT_EQ(claims[3].verdict, "no detectable difference");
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
  const CommandResult remote = RunCommand(
      {BinDir() + "/rpgpe", "experiment", "all", "--runs", std::to_string(kRuns), "--out",
       dir + "/remote", "--coordinator", cluster.address(), "--figure-format", "svg,pdf"});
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
      // The gnuplot figures (not brush's own renderings) also as SVG and PDF.
      if (png.rfind("brush-", 0) == 0) continue;
      const std::string stem = dir + "/remote/" + e.name + "/" + png.substr(0, png.size() - 4);
      const std::string svg = ReadFile(stem + ".svg");
      EXPECT_THAT(svg, StartsWith("<?xml")) << png;
      EXPECT_THAT(svg, HasSubstr("<svg")) << png;
      EXPECT_GT(svg.size(), 5000u) << png;
      const std::string pdf = ReadFile(stem + ".pdf");
      EXPECT_THAT(pdf, StartsWith("%PDF-")) << png;
      EXPECT_GT(pdf.size(), 5000u) << png;
    }
    for (const std::string& row : e.summary_rows) EXPECT_THAT(summary, HasSubstr(row));
  }
  // Every claim row carries n, mean, CI, p, Holm p and a verdict: "too
  // few runs" below 5 pairs (every experiment here but trajectories, which
  // pools 3 starts x 2 runs = 6 pairs), a verdict at the Holm level above.
  int claims = 0, too_few = 0;
  for (const std::string& line : Lines(summary)) {
    if (line.find("] | ") == std::string::npos) continue;  // the CI column ends a claim row
    ++claims;
    std::vector<std::string> cells;
    std::stringstream row(line);
    std::string cell;
    while (std::getline(row, cell, '|')) cells.push_back(cell);
    // "", claim, n, mean, CI, p, Holm p, verdict
    ASSERT_EQ(cells.size(), 8u) << line;
    const int n = std::stoi(cells[2]);
    const std::string verdict = cells[7].substr(1, cells[7].size() - 2);
    if (n < 5) {
      ++too_few;
      EXPECT_EQ(verdict, "too few runs (n = " + std::to_string(n) + " < 5)") << line;
      EXPECT_EQ(cells[6], " n/a ") << line;  // no Holm p without a verdict
    } else {
      EXPECT_EQ(n, 6) << line;
      EXPECT_TRUE(verdict == "reproduced" || verdict == "not reproduced" || verdict == "opposite")
          << line;
      EXPECT_GE(std::stod(cells[6]), std::stod(cells[5])) << line;  // Holm p >= p
    }
  }
  EXPECT_EQ(claims, 3 + 12 + 7 + 7 + 2);  // trajectories, one-step, lq, mountain car, brush
  EXPECT_EQ(too_few, 12 + 7 + 7 + 2);
  // The same claims on stdout, one line each with the interval and both p.
  int printed = 0;
  for (const std::string& line : Lines(remote.out)) {
    if (line.find("95% CI [") != std::string::npos && line.find("Holm p = ") != std::string::npos) {
      ++printed;
    }
  }
  EXPECT_EQ(printed, claims);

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

// The head-to-head on the cartpole plugin through a coordinator whose
// workers load it, then in-process: the same pilot and reported data byte
// for byte; the pilot's seeds are not the reported runs'; every comparison
// has a verdict of the head-to-head kind. (One environment keeps the test
// short; the others run the same code.)
TEST(HeadToHead, ThroughTheCoordinatorWithAPluginThenLocalGivesTheSameData) {
  const std::string dir = MakeTempDir("rpgpe-h2h");
  Cluster cluster(dir);
  ASSERT_FALSE(cluster.StartCoordinator().empty());
  cluster.StartWorker(1, {"--plugin", PluginPath("cartpole")});
  cluster.StartWorker(1, {"--plugin", PluginPath("cartpole")});
  ASSERT_TRUE(cluster.WaitForWorkers(2, 20000));
  const std::vector<std::string> common = {
      "--envs",     "cartpole", "--pilot-runs", "5",
      "--max-runs", "20",       "--plugin",     PluginPath("cartpole")};
  std::vector<std::string> remote_args = {
      BinDir() + "/rpgpe", "experiment",    "head-to-head",   "--out",
      dir + "/remote",     "--coordinator", cluster.address()};
  remote_args.insert(remote_args.end(), common.begin(), common.end());
  const CommandResult remote = RunCommand(remote_args);
  ASSERT_EQ(remote.exit_code, 0) << remote.err;

  constexpr int kVariants = 10, kComparisons = 10;
  const std::string summary = ReadFile(dir + "/remote/summary.md");
  // The verdict table: one row per comparison, a cell per environment.
  EXPECT_THAT(summary, HasSubstr("| comparison | cartpole |"));
  EXPECT_THAT(summary, HasSubstr("| R-PGPE_OB vs PGPE_OB | "));
  EXPECT_THAT(summary, HasSubstr("| field with the R-PGPE_OB estimator vs field with the "
                                 "PGPE_OB estimator | "));
  // The pilot chose the runs: 20 (the floor, and --max-runs).
  EXPECT_THAT(summary, HasSubstr("Reported runs: **20**"));
  constexpr int kIterations = 20;  // cartpole's in the head-to-head
  const std::string env = "cartpole";
  const std::string base = dir + "/remote/head-to-head/" + env;
  const std::vector<std::string> reported = Lines(ReadFile(base + "/" + env + ".csv"));
  const std::vector<std::string> pilot = Lines(ReadFile(base + "-pilot/" + env + "-pilot.csv"));
  ASSERT_FALSE(reported.empty());
  ASSERT_FALSE(pilot.empty());
  EXPECT_EQ(reported.size() - 1, static_cast<size_t>(kVariants * 20 * (kIterations + 1)));
  EXPECT_EQ(pilot.size() - 1, static_cast<size_t>(kVariants * 5 * (kIterations + 1)));
  // Column 7 is the seed: the pilot's set and the reported set are disjoint.
  // (Column 2, the quoted variant label, may hold a comma.)
  auto seeds = [](const std::vector<std::string>& lines) {
    std::set<std::string> out;
    for (size_t i = 1; i < lines.size(); ++i) {
      const std::string& line = lines[i];
      const size_t close = line.find("\",", line.find(",\"") + 2);
      std::stringstream row(line.substr(close + 2));  // from column 3
      std::string cell;
      for (int c = 3; c <= 7; ++c) std::getline(row, cell, ',');
      out.insert(cell);
    }
    return out;
  };
  const std::set<std::string> a = seeds(reported), b = seeds(pilot);
  EXPECT_EQ(a.size(), 20u);
  EXPECT_EQ(b.size(), 5u);
  for (const std::string& seed : b) EXPECT_EQ(a.count(seed), 0u) << seed;
  EXPECT_THAT(ReadFile(base + "/" + env + ".png"), StartsWith("\x89PNG\r\n\x1a\n"));
  int verdicts = 0;
  for (const std::string& line : Lines(remote.out)) {
    if (line.rfind("head-to-head: ", 0) != 0) continue;
    ++verdicts;
    EXPECT_TRUE(line.find(" is better (") != std::string::npos ||
                line.find(": no detectable difference (") != std::string::npos)
        << line;
  }
  EXPECT_EQ(verdicts, kComparisons);

  std::vector<std::string> local_args = {BinDir() + "/rpgpe", "experiment", "head-to-head", "--out",
                                         dir + "/local",      "--local",    "--no-plot"};
  local_args.insert(local_args.end(), common.begin(), common.end());
  const CommandResult local = RunCommand(local_args);
  ASSERT_EQ(local.exit_code, 0) << local.err;
  for (const std::string name : {"cartpole", "cartpole-pilot"}) {
    const std::string file = "/head-to-head/" + name + "/" + name + ".csv";
    EXPECT_EQ(ReadFile(dir + "/local" + file), ReadFile(dir + "/remote" + file)) << name;
  }
}

TEST(HeadToHead, RunsOverrideThePilotsChoiceAndNoPilotMeansNoPilotJobs) {
  const std::string dir = MakeTempDir("rpgpe-h2h-runs");
  const CommandResult with_pilot =
      RunCommand({BinDir() + "/rpgpe", "experiment", "head-to-head", "--local", "--no-plot",
                  "--envs", "lq", "--runs", "5", "--pilot-runs", "5", "--out", dir + "/a"});
  ASSERT_EQ(with_pilot.exit_code, 0) << with_pilot.err;
  EXPECT_THAT(ReadFile(dir + "/a/summary.md"), HasSubstr("Reported runs: **5** (--runs)"));
  EXPECT_EQ(Lines(ReadFile(dir + "/a/head-to-head/lq/lq.csv")).size() - 1, 10u * 5 * 51);
  const CommandResult no_pilot =
      RunCommand({BinDir() + "/rpgpe", "experiment", "head-to-head", "--local", "--no-plot",
                  "--envs", "lq", "--runs", "5", "--pilot-runs", "0", "--out", dir + "/b"});
  ASSERT_EQ(no_pilot.exit_code, 0) << no_pilot.err;
  EXPECT_FALSE(std::filesystem::exists(dir + "/b/head-to-head/lq-pilot"));
  EXPECT_THAT(ReadFile(dir + "/b/summary.md"), Not(HasSubstr("Pilot (")));
  // The reported runs do not depend on whether a pilot ran.
  EXPECT_EQ(ReadFile(dir + "/a/head-to-head/lq/lq.csv"),
            ReadFile(dir + "/b/head-to-head/lq/lq.csv"));
}

TEST(HeadToHead, AnEnvironmentThatIsNotLoadedOrUnknownIsAUsageError) {
  const std::string dir = MakeTempDir("rpgpe-h2h-bad");
  const CommandResult no_plugin = RunCommand({BinDir() + "/rpgpe", "experiment", "head-to-head",
                                              "--local", "--envs", "cartpole", "--out", dir});
  EXPECT_EQ(no_plugin.exit_code, 2) << no_plugin.err;
  EXPECT_THAT(no_plugin.err, HasSubstr("--envs: environment 'cartpole' is not available"));
  EXPECT_THAT(no_plugin.err, HasSubstr("--plugin"));
  const CommandResult unknown = RunCommand({BinDir() + "/rpgpe", "experiment", "head-to-head",
                                            "--local", "--envs", "lq,pong", "--out", dir});
  EXPECT_EQ(unknown.exit_code, 2) << unknown.err;
  const CommandResult one_pilot_run =
      RunCommand({BinDir() + "/rpgpe", "experiment", "head-to-head", "--local", "--envs", "lq",
                  "--pilot-runs", "1", "--out", dir});
  EXPECT_EQ(one_pilot_run.exit_code, 2) << one_pilot_run.err;
  EXPECT_THAT(one_pilot_run.err, HasSubstr("--pilot-runs: 0 (no pilot) or at least 2"));
  EXPECT_THAT(unknown.err,
              HasSubstr("--envs: unknown environment 'pong'; accepted: lq, mountain-car, brush, "
                        "cartpole"));
}

TEST(ExperimentCommand, FiveRunsGiveHolmVerdictsAndTheXAxisChoosesTheCurvesColumn) {
  const std::string dir = MakeTempDir("rpgpe-exp-axis");
  const CommandResult episodes =
      RunCommand({BinDir() + "/rpgpe", "experiment", "lq", "--runs", "5", "--local", "--no-plot",
                  "--out", dir + "/episodes", "--x-axis", "episodes"});
  ASSERT_EQ(episodes.exit_code, 0) << episodes.err;
  // Every claim has a verdict at n = 5, and Holm p >= p on each line.
  int verdicts = 0;
  for (const std::string& line : Lines(episodes.out)) {
    if (line.find("n = 5)") == std::string::npos) continue;
    ++verdicts;
    EXPECT_THAT(line, ::testing::Not(HasSubstr("too few runs"))) << line;
  }
  EXPECT_EQ(verdicts, 7);
  // Columns: iteration, episodes (k N, N = 2), mean, se, n; the script plots
  // column 2.
  const std::vector<std::string> dat = Lines(ReadFile(dir + "/episodes/lq/lq-curves.dat"));
  ASSERT_GT(dat.size(), 4u);
  EXPECT_EQ(dat[1], "# iteration episodes mean se n");
  EXPECT_THAT(dat[2], StartsWith("0 0 "));
  EXPECT_THAT(dat[3], StartsWith("1 2 "));
  const std::string script = ReadFile(dir + "/episodes/lq/lq.gp");
  EXPECT_THAT(script, HasSubstr("using 2:3 with lines"));
  EXPECT_THAT(script, HasSubstr("using 2:($3-$4):($3+$4) with filledcurves"));
  EXPECT_THAT(script, HasSubstr("training episodes"));
  // Seconds: a sixth column (only with this axis), plotted.
  const CommandResult seconds =
      RunCommand({BinDir() + "/rpgpe", "experiment", "lq", "--runs", "5", "--local", "--no-plot",
                  "--out", dir + "/seconds", "--x-axis", "seconds"});
  ASSERT_EQ(seconds.exit_code, 0) << seconds.err;
  EXPECT_EQ(Lines(ReadFile(dir + "/seconds/lq/lq-curves.dat"))[1],
            "# iteration episodes mean se n seconds");
  EXPECT_THAT(ReadFile(dir + "/seconds/lq/lq.gp"), HasSubstr("using 6:3 with lines"));
  EXPECT_THAT(Lines(ReadFile(dir + "/seconds/lq/lq-curves.csv"))[0], HasSubstr(",seconds_mean"));
  // The claims do not depend on the axis.
  EXPECT_EQ(seconds.out, episodes.out);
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
  const CommandResult axis =
      RunCommand({BinDir() + "/rpgpe", "experiment", "lq", "--local", "--x-axis", "minutes"});
  EXPECT_EQ(axis.exit_code, 2);
  EXPECT_THAT(axis.err, HasSubstr("--x-axis"));
  const CommandResult format = RunCommand(
      {BinDir() + "/rpgpe", "experiment", "lq", "--local", "--figure-format", "png,gif"});
  EXPECT_EQ(format.exit_code, 2);
  EXPECT_THAT(format.err, HasSubstr("--figure-format"));
  const CommandResult both = RunCommand(
      {BinDir() + "/rpgpe", "experiment", "lq", "--local", "--coordinator", "127.0.0.1:1"});
  EXPECT_EQ(both.exit_code, 2);
}

}  // namespace
}  // namespace rpgpe
