// The field's PGPE against the paper's (issue 17): on lq, mountain car,
// brush and the cart-pole plugin, the paper's methods with the paper's step
// against SyS-PGPE + ClipUp + centered ranks and its ablations.
//
// Per environment:
//   1. a pilot of options.pilot_runs runs per variant on a seed stream
//      disjoint from the reported runs' (CurvesConfig::seed_stream 1);
//   2. from the pilot's paired differences, the runs each comparison needs
//      (PairedRunsNeeded at level 0.05 / m, m = the comparisons of the
//      family: Holm's strictest step, power 0.8); the reported n is the
//      largest of those that do not exceed options.max_runs (at least
//      kMinReportedRuns), or options.runs when given;
//   3. the reported runs (stream 0), the curves, the table and the paired
//      tests, Holm-adjusted per environment.
// Comparisons whose pilot difference would need more than max_runs runs are
// listed as such: at the reported n they are expected to show no detectable
// difference, which says the difference is small, not that it is zero.
#include <algorithm>
#include <cmath>
#include <map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "common/environment.h"
#include "common/statistics.h"
#include "experiments/curves.h"
#include "experiments/experiments.h"

namespace rpgpe {
namespace {

// The field's configuration and its ablations. ClipUp's parameters come
// from the environment's base request (HeadToHeadEnv).
const Variant kField{"field (SyS+ClipUp+ranks)",
                     "sys-pgpe",
                     "paper",
                     "symmetric",
                     "centered-ranks",
                     "clipup",
                     1.0,
                     "#9467bd",
                     0};
const Variant kFieldNoRanks{
    "field without ranks", "sys-pgpe", "paper", "symmetric", "none", "clipup", 1.0, "#ff7f0e", 0};
const Variant kFieldNoClipUp{"field with the normalized step",
                             "sys-pgpe",
                             "paper",
                             "symmetric",
                             "centered-ranks",
                             "normalized",
                             1.0,
                             "#8c564b",
                             0};
const Variant kFieldPgpeOb{"field with the PGPE_OB estimator",
                           "pgpe-ob",
                           "paper",
                           "symmetric",
                           "centered-ranks",
                           "clipup",
                           1.0,
                           "#17becf",
                           0};
const Variant kFieldRPgpeOb{"field with the R-PGPE_OB estimator",
                            "r-pgpe-ob",
                            "paper",
                            "symmetric",
                            "centered-ranks",
                            "clipup",
                            1.0,
                            "#e377c2",
                            0};
// Centered ranks bring returns to [-0.5, 0.5], and V grows with the square
// of the returns' scale while grad J grows with it linearly, so the paper's
// lambda range ([1e-8, 1e-2] times the returns' scale, in effect) weighs the
// regularizer much less on ranks than on raw returns. This variant scales
// lambda0 and the schedule's bounds by 100 (a sensitivity check).
constexpr double kRankLambdaScale = 100.0;
const Variant kFieldRPgpeObStrong{"field with the R-PGPE_OB estimator, lambda x100",
                                  "r-pgpe-ob",
                                  "paper",
                                  "symmetric",
                                  "centered-ranks",
                                  "clipup",
                                  kRankLambdaScale,
                                  "#e377c2",
                                  2};

std::vector<Variant> HeadToHeadVariants() {
  return {kPgpe,         kPgpeOb,        kRPgpeOb,     kRPgpeObExact, kField,
          kFieldNoRanks, kFieldNoClipUp, kFieldPgpeOb, kFieldRPgpeOb, kFieldRPgpeObStrong};
}

// (a, b): "a vs b", a positive difference means a ends higher.
std::vector<std::pair<std::string, std::string>> HeadToHeadComparisons() {
  return {
      {kRPgpeOb.label, kPgpeOb.label},                  // the paper's regularizer, the paper's step
      {kField.label, kRPgpeOb.label},                   // the field against the paper's best
      {kField.label, kPgpe.label},                      // ... and against plain PGPE
      {kField.label, kFieldNoRanks.label},              // what centered ranks add
      {kField.label, kFieldNoClipUp.label},             // what ClipUp adds
      {kField.label, kFieldPgpeOb.label},               // SyS against PGPE_OB's estimator
      {kFieldRPgpeOb.label, kFieldPgpeOb.label},        // the regularizer on top of the field
      {kFieldRPgpeOb.label, kField.label},              // ... against the field itself
      {kFieldRPgpeObStrong.label, kFieldPgpeOb.label},  // ... with a 100 x larger lambda
      {kRPgpeObExact.label, kRPgpeOb.label},            // exact grad V vs the paper's form
  };
}

// The paper's normalized step has length alpha = 1 (JobSpec's default, used
// by every learning-curve experiment). ClipUp gets EvoTorch's recommended
// ratio learning_rate = max_speed / 2 with its top speed equal to that step
// length, so it never moves eta further per iteration than the paper's step
// moves rho; momentum 0.9; tau as EvoTorch's PGPE: learning rate 0.1, at
// most 20% relative change per step.
constexpr double kPaperStepLength = 1.0;

void SetClipUp(JobRequest* r) {
  r->step.alpha = kPaperStepLength;
  r->step.learning_rate = kPaperStepLength / 2;
  r->step.max_speed = kPaperStepLength;
  r->step.momentum = 0.9;
  r->step.tau_learning_rate = 0.1;
  r->step.tau_max_change = 0.2;
}

struct HeadToHeadEnv {
  std::string env;    // environment name
  std::string title;  // for the figure
  JobRequest base;
  std::string note;
};

std::vector<HeadToHeadEnv> Environments() {
  std::vector<HeadToHeadEnv> envs;
  {  // Fig. 4's configuration.
    HeadToHeadEnv e{"lq", "illustrative task (lq)", {}, ""};
    e.base = LqCurvesRequest();
    e.note =
        "Fig. 4's configuration: N = 2, 50 iterations, lambda0 = 1e-5, eta_0 ~ N(0, 1), tau_0 = "
        "1, 100 test episodes. With N = 2 the symmetric variants draw one antithetic pair, so "
        "SyS-PGPE's tau part is identically 0 (its batch-mean baseline equals the pair's mean: "
        "the (1 - 1/M) factor of docs/estimators-field.md is 0) and only eta moves.";
    envs.push_back(e);
  }
  {  // Fig. 5's configuration.
    HeadToHeadEnv e{"mountain-car", "mountain car", {}, ""};
    e.base = MountainCarCurvesRequest();
    e.note =
        "Fig. 5's configuration: N = 10 (5 pairs for the symmetric variants), horizon 40, 50 "
        "iterations, lambda0 = 1e-6, eta_0 ~ N(0, 1), tau_0 = 1, 100 test episodes.";
    envs.push_back(e);
  }
  {  // Fig. 7's configuration, the test return every 5th iteration.
    HeadToHeadEnv e{"brush", "sumi-e brush strokes (our reconstruction)", {}, ""};
    e.base = BrushCurvesRequest();
    e.base.test_interval = 5;  // the figure's test return every 5th iteration, not every one
    e.note =
        "Fig. 7's configuration: N = 60 (30 pairs), horizon 30, discount 0.99, 50 iterations, "
        "lambda0 = 1e-6, eta_0 = 0, tau_0 = 1, 60 test episodes on the test strokes, measured "
        "every 5th iteration (the curves' points) and after the last.";
    envs.push_back(e);
  }
  {  // The plugin example (examples/plugins/cartpole).
    HeadToHeadEnv e{"cartpole", "cart-pole (the plugin example)", {}, ""};
    e.base.env.name = "cartpole";
    e.base.samples = 10;
    e.base.iterations = 20;
    e.base.lambda.lambda0 = 1e-6;
    e.base.test_episodes = 20;
    e.base.test_interval = 1;
    e.note =
        "The plugin example (examples/plugins/cartpole, Gymnasium's CartPole-v1 dynamics with a "
        "continuous force): its defaults (horizon 500, discount 0.99, linear policy on the 4 "
        "state variables; a pole kept up for all 500 steps scores 99.34), N = 10 (5 pairs), 20 "
        "iterations, lambda0 = 1e-6, eta_0 ~ N(0, 1), tau_0 = 1, 20 test episodes.";
    envs.push_back(e);
  }
  for (HeadToHeadEnv& e : envs) SetClipUp(&e.base);
  return envs;
}

CurvesConfig ConfigFor(const HeadToHeadEnv& e, int stream) {
  CurvesConfig c;
  c.name = e.env;
  c.seed_name = "head-to-head-" + e.env;
  c.seed_stream = stream;
  c.title = absl::StrCat("head-to-head: ", e.title, stream ? " (pilot)" : "");
  c.variants = HeadToHeadVariants();
  c.base = e.base;
  c.comparisons = HeadToHeadComparisons();
  c.exact_vs_paper = false;  // it is one of the comparisons
  c.paper_claims_note = e.note + "\n";
  return c;
}

// The reported runs: at least this many (so that every comparison has a
// verdict and the bands mean something).
constexpr int kMinReportedRuns = 20;

// The paired comparisons' power, and their level 0.05 / m (Holm's
// strictest step) for the m comparisons of a family.
constexpr double kPower = 0.8;
double ComparisonLevel() { return kFamilyAlpha / HeadToHeadComparisons().size(); }

// The environments options.envs names (all when empty), each available in
// this process; then the run options checked. InvalidArgument naming the
// flag otherwise.
absl::StatusOr<std::vector<HeadToHeadEnv>> ChosenEnvironments(const ExperimentOptions& options) {
  std::vector<HeadToHeadEnv> envs = Environments();
  std::vector<std::string> known;
  for (const HeadToHeadEnv& e : envs) known.push_back(e.env);
  if (!options.envs.empty()) {
    std::vector<HeadToHeadEnv> chosen;
    for (const std::string& name : options.envs) {
      auto it = std::find_if(envs.begin(), envs.end(),
                             [&](const HeadToHeadEnv& e) { return e.env == name; });
      if (it == envs.end()) {
        return absl::InvalidArgumentError(absl::StrCat(
            "--envs: unknown environment '", name, "'; accepted: ", absl::StrJoin(known, ", ")));
      }
      chosen.push_back(*it);
    }
    envs = std::move(chosen);
  }
  // Every environment must be known here (the jobs are resolved in this
  // process, also when a coordinator runs them): the plugin needs --plugin.
  for (const HeadToHeadEnv& e : envs) {
    if (!EnvironmentRegistry::Global().Info(e.env).ok()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "--envs: environment '", e.env,
          "' is not available in this process; load it with --plugin PATH (for cartpole: "
          "build/plugins/cartpole.so; the coordinator's workers need the same --plugin), or "
          "leave it out with --envs ",
          absl::StrJoin(known.begin(), known.end() - 1, ",")));
    }
  }
  if (options.max_runs < kMinReportedRuns) {
    return absl::InvalidArgumentError(absl::StrCat("--max-runs: must be at least ",
                                                   kMinReportedRuns, ", got ", options.max_runs));
  }
  if (options.pilot_runs == 1) {
    return absl::InvalidArgumentError(
        "--pilot-runs: 0 (no pilot) or at least 2 (a spread needs two runs), got 1");
  }
  return envs;
}

// The report's opening: the variants and how they are compared.
std::string VariantsNote() {
  return absl::StrCat(
      "Variants: the paper's PGPE, PGPE_OB and R-PGPE_OB (both grad V forms) with the paper's "
      "normalized step (length ",
      kPaperStepLength,
      ") and i.i.d. samples; the field's configuration (SyS-PGPE, symmetric sampling, ClipUp, "
      "centered ranks); and the field's configuration without ranks, with the paper's step "
      "instead of ClipUp, and with PGPE_OB's or R-PGPE_OB's estimator instead of SyS-PGPE's "
      "(on the same symmetric samples, ranks and ClipUp), the last also with lambda0 and the "
      "lambda "
      "bounds times 100. ClipUp: learning rate ",
      kPaperStepLength / 2, ", maximum speed ", kPaperStepLength,
      ", momentum 0.9; tau learning rate 0.1, at most 20% change per step. All variants of a run "
      "share its seed (paired comparisons); the ten comparisons of each environment are one Holm "
      "family. A comparison \"A vs B\" is positive when A ends higher.\n\n");
}

// Adds `from`'s files, which RunCurves wrote under sub.out_dir, to `to`.
void AddFiles(const ExperimentReport& from, ExperimentReport* to) {
  for (const std::string& f : from.files) to->files.push_back("head-to-head/" + f);
}

// The pilot of environment e (options.pilot_runs runs per variant, seed
// stream 1): its files go into *report, *runs becomes the largest need
// within options.max_runs (unless --runs gave it); returns the pilot's
// markdown.
absl::StatusOr<std::string> RunPilot(const HeadToHeadEnv& e, JobRunner& runner,
                                     const ExperimentOptions& options, const ExperimentOptions& sub,
                                     std::ostream& log, int* runs, ExperimentReport* report) {
  CurvesConfig pilot = ConfigFor(e, 1);
  pilot.name = e.env + "-pilot";
  pilot.runs = options.pilot_runs;
  log << "head-to-head " << e.env << ": pilot of " << options.pilot_runs << " runs\n";
  absl::StatusOr<ExperimentReport> p = RunCurves(pilot, runner, sub, log);
  if (!p.ok()) return p.status();
  AddFiles(*p, report);
  const int m = static_cast<int>(HeadToHeadComparisons().size());
  int needed_max = kMinReportedRuns;
  std::vector<std::string> beyond;
  std::string pilot_md;
  absl::StrAppend(&pilot_md, "Pilot (", options.pilot_runs,
                  " runs per variant, seeds disjoint from the reported runs'): the runs each "
                  "comparison needs to resolve the pilot's mean difference with power ",
                  kPower, " at level 0.05 / ", m, " (PairedRunsNeeded):\n\n",
                  "| comparison | pilot mean difference | pilot sd | runs needed |\n"
                  "|---|---|---|---|\n");
  for (const ClaimResult& c : p->claims) {
    const double sd = c.se * std::sqrt(static_cast<double>(c.n));
    // sd is NaN below 2 pilot runs (rejected by ChosenEnvironments).
    const int needed =
        std::isnan(sd) ? -1
                       : PairedRunsNeeded(c.mean, sd, ComparisonLevel(), kPower, options.max_runs);
    const bool identical = c.mean == 0.0 && sd == 0.0;
    std::string needed_text = identical                   ? "none: identical in every pilot run"
                              : needed < 0                ? "n/a"
                              : needed > options.max_runs ? absl::StrCat("> ", options.max_runs)
                                                          : absl::StrCat(needed);
    if (needed > options.max_runs && !identical) beyond.push_back(c.claim);
    if (needed > 0 && needed <= options.max_runs) needed_max = std::max(needed_max, needed);
    absl::StrAppend(&pilot_md, "| ", c.claim, " | ", SignedNum4(c.mean), " | ",
                    std::isnan(sd) ? std::string("n/a") : absl::StrFormat("%.4g", sd), " | ",
                    needed_text, " |\n");
  }
  if (*runs <= 0) *runs = needed_max;
  absl::StrAppend(&pilot_md, "\nReported runs: **", *runs, "**",
                  options.runs > 0
                      ? " (--runs)"
                      : absl::StrCat(" (the largest need within --max-runs ", options.max_runs,
                                     ", at least ", kMinReportedRuns, ")"),
                  ".");
  if (!beyond.empty()) {
    absl::StrAppend(&pilot_md,
                    " Beyond --max-runs at the pilot's difference: ", absl::StrJoin(beyond, "; "),
                    " (expect no detectable difference: the gap, if any, is small).");
  }
  pilot_md += "\n\n";
  return pilot_md;
}

// One table of verdicts: a row per comparison, a column per environment
// (verdicts[env][comparison]).
std::string VerdictTable(const std::vector<HeadToHeadEnv>& envs,
                         const std::vector<std::vector<ClaimResult>>& verdicts) {
  const std::vector<std::pair<std::string, std::string>> comparisons = HeadToHeadComparisons();
  std::string table = "| comparison |";
  std::string rule = "|---|";
  for (const HeadToHeadEnv& e : envs) {
    absl::StrAppend(&table, " ", e.env, " |");
    rule += "---|";
  }
  absl::StrAppend(&table, "\n", rule, "\n");
  for (size_t k = 0; k < comparisons.size(); ++k) {
    absl::StrAppend(&table, "| ", comparisons[k].first, " vs ", comparisons[k].second, " |");
    for (const std::vector<ClaimResult>& claims : verdicts) {
      const ClaimResult& c = claims[k];
      absl::StrAppend(&table, " ", c.verdict, ": ", SignedNum4(c.mean), " [", SignedNum4(c.ci_low),
                      ", ", SignedNum4(c.ci_high), "], Holm p ",
                      std::isnan(c.p_holm) ? std::string("n/a") : absl::StrFormat("%.2g", c.p_holm),
                      ", n ", c.n, " |");
    }
    table += "\n";
  }
  return table;
}

}  // namespace

absl::StatusOr<ExperimentReport> RunHeadToHead(JobRunner& runner, const ExperimentOptions& options,
                                               std::ostream& log) {
  absl::StatusOr<std::vector<HeadToHeadEnv>> envs = ChosenEnvironments(options);
  if (!envs.ok()) return envs.status();
  ExperimentOptions sub = options;
  sub.out_dir = options.out_dir + "/head-to-head";

  ExperimentReport report;
  report.name = "head-to-head";
  report.title = "Head-to-head: the paper's PGPE against the field's";
  std::string md = VariantsNote();
  std::vector<std::vector<ClaimResult>> verdicts;  // [env][comparison]
  for (const HeadToHeadEnv& e : *envs) {
    int runs = options.runs;
    std::string pilot_md;
    if (options.pilot_runs > 0) {
      absl::StatusOr<std::string> pilot = RunPilot(e, runner, options, sub, log, &runs, &report);
      if (!pilot.ok()) return pilot.status();
      pilot_md = *std::move(pilot);
    } else if (runs <= 0) {
      runs = 100;
    }
    CurvesConfig config = ConfigFor(e, 0);
    config.runs = runs;
    log << "head-to-head " << e.env << ": " << runs << " runs\n";
    absl::StatusOr<ExperimentReport> r = RunCurves(config, runner, sub, log);
    if (!r.ok()) return r.status();
    AddFiles(*r, &report);
    absl::StrAppend(
        &md, "### ", e.title, "\n\n", pilot_md,
        absl::StrReplaceAll(r->markdown, {{"@DIR@", absl::StrCat("@DIR@", e.env, "/")}}), "\n");
    verdicts.push_back(r->claims);
    for (ClaimResult c : r->claims) {
      c.claim = absl::StrCat(e.env, ": ", c.claim);
      report.claims.push_back(std::move(c));
    }
  }
  report.markdown = absl::StrCat("Verdicts (mean difference of final test returns, 95% CI):\n\n",
                                 VerdictTable(*envs, verdicts), "\n", md);
  return report;
}

}  // namespace rpgpe
