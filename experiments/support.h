// What the experiments share (internal to experiments/): the
// variants (methods) compared, per-run seeds, job building, the output
// directory with its CSVs and gnuplot figures, paired claims, and the
// J(eta, tau) grid of the illustrative task.
#ifndef RPGPE_EXPERIMENTS_SUPPORT_H_
#define RPGPE_EXPERIMENTS_SUPPORT_H_

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <optional>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "common/job_spec.h"
#include "experiments/experiment.h"
#include "experiments/job_runner.h"
#include "experiments/plot.h"

namespace rpgpe {

// ------------------------------------------------------------ methods

struct Variant {
  std::string label;              // as in the paper: "PGPE", "R-PGPE_OB", ...
  std::string method;             // job spec name
  std::string variance_gradient;  // "paper" or "exact"
  // Overrides of the experiment's base request ("" = the base's): sampling
  // ("iid", "symmetric"), fitness_shaping ("none", "centered-ranks") and the
  // step kind (its parameters stay the base's).
  std::string sampling = "";
  std::string fitness_shaping = "";
  std::string step = "";
  // > 0 and != 1: multiplies the base's lambda0, lambda min and lambda max
  // (a sensitivity check of the regularization weight).
  double lambda_scale = 1.0;
  // Drawing: "" = the method's colour (ColourOf); gnuplot dash type (0 =
  // solid, or dashed for the exact-grad-V variants).
  std::string colour = "";
  int dash = 0;
};

inline const Variant kPgpe{"PGPE", "pgpe", "paper"};
inline const Variant kPgpeOb{"PGPE_OB", "pgpe-ob", "paper"};
inline const Variant kRPgpe{"R-PGPE", "r-pgpe", "paper"};
inline const Variant kRPgpeOb{"R-PGPE_OB", "r-pgpe-ob", "paper"};
inline const Variant kRPgpeExact{"R-PGPE (exact grad V)", "r-pgpe", "exact"};
inline const Variant kRPgpeObExact{"R-PGPE_OB (exact grad V)", "r-pgpe-ob", "exact"};

// The paper's four methods, and the same with the exact-grad-V variants.
const std::vector<Variant>& PaperVariants();
const std::vector<Variant>& VariantsWithExact();

// The paper's colours: PGPE green, PGPE_OB blue, R-PGPE black, R-PGPE_OB
// red (the exact-grad-V variants are drawn dashed in their method's colour).
// A variant with its own colour keeps it.
std::string ColourOf(const Variant& v);

// ------------------------------------------------------------ jobs

// The seed of run `run` from start `start` of `experiment`; `tag` separates
// a run's training job (0) from its probe jobs (1, ...). Shared by every
// method. Below 2^53 so JSON readers keep it exact.
uint64_t RunSeed(uint64_t base, const std::string& experiment, int start, int run, int tag);

struct ExperimentJob {
  int variant = 0;
  int start = 0;
  int run = 0;
  uint64_t seed = 0;
  JobSpec spec;
};

// The starts (eta_0) of Figs. 1-3 on the illustrative task.
inline constexpr double kLqStarts[] = {-1.6, -0.8, -0.1};

// A request on the illustrative task (lq) with the environment's defaults.
JobRequest LqRequest();

// A job of the illustrative task from one start: method `variant`, N
// samples, K iterations, eta_0 = start, every tau_i = tau0, the given
// lambda0 and test episodes.
JobRequest LqStartRequest(const Variant& variant, int samples, int iterations, double start,
                          double tau0, double lambda0, int test_episodes);

// The jobs of Figs. 1-3: each variant from each of kLqStarts (tau_0 =
// tau0), `runs` runs each, N = 10, K = iterations, lambda0 = 1e-5 (or
// options.lambda0), 100 test episodes; the seed of (start, run) is shared by
// the variants.
absl::StatusOr<std::vector<ExperimentJob>> LqStartJobs(const std::string& name,
                                                       const ExperimentOptions& options,
                                                       const std::vector<Variant>& variants,
                                                       int runs, int iterations, double tau0);

// Resolves an experiment's job; Internal naming `what` when it does not
// resolve (a bug in the experiment, not the user's input).
absl::StatusOr<JobSpec> ToSpec(const JobRequest& request, const std::string& what);

// Job (variant, start, run): `request` with its seed set to `seed`, resolved
// (ToSpec naming `what`).
absl::StatusOr<ExperimentJob> MakeJob(int variant, int start, int run, uint64_t seed,
                                      JobRequest request, const std::string& what);

// Runs the jobs; Aborted naming the first that failed.
absl::StatusOr<std::vector<JobOutcome>> RunJobs(JobRunner& runner,
                                                const std::vector<ExperimentJob>& jobs,
                                                const std::string& label, std::ostream& log);

// ------------------------------------------------------------ output

// "x.png" -> "x.svg".
std::string ReplaceExtension(const std::string& png, const std::string& format);
// A PNG gnuplot script turned into `format` ("svg" or "pdf"): every
// `set terminal pngcairo size W,H` becomes the svg terminal at the same size
// in pixels or pdfcairo at W/72 x H/72 inches (pngcairo draws fonts at 72
// dpi, so the proportions stay), every '.png' output name gets the format's
// extension; the rest of the terminal options (font, noenhanced) are kept.
std::string FigureScript(const std::string& png_script, const std::string& format);

// An experiment's output directory: options.out_dir/NAME/.
class ExperimentOutput {
 public:
  ExperimentOutput(const ExperimentOptions& options, std::string name)
      : options_(options), name_(std::move(name)), dir_(options.out_dir + "/" + name_) {}

  absl::Status Prepare() {
    std::error_code ec;
    std::filesystem::create_directories(dir_, ec);
    if (ec) {
      return absl::InvalidArgumentError(
          absl::StrCat("--out: cannot create '", dir_, "': ", ec.message()));
    }
    return absl::OkStatus();
  }

  const std::string& dir() const { return dir_; }

  // Writes `text` to dir/file and remembers it.
  absl::Status Write(const std::string& file, const std::string& text) {
    std::ofstream out(dir_ + "/" + file, std::ios::trunc);
    out << text;
    out.close();
    if (!out) return absl::DataLossError(absl::StrCat("cannot write ", dir_, "/", file));
    files_.push_back(name_ + "/" + file);
    return absl::OkStatus();
  }

  // Writes the gnuplot script and, when plotting, runs it; `pngs` are the
  // images it draws. `script` draws PNGs (it starts with `set terminal
  // pngcairo size W,H ...` and names its outputs 'X.png'); for each other
  // format in options.figure_formats the same script follows with the
  // terminal and output names replaced (FigureScript), in the one NAME.gp.
  absl::Status Plot(const std::string& script, const std::vector<std::string>& pngs) {
    const std::string file = name_ + ".gp";
    std::string all = script;
    std::vector<std::string> drawn = pngs;
    for (const std::string& format : options_.figure_formats) {
      if (format == "png") continue;
      absl::StrAppend(&all, "\nreset\n", FigureScript(script, format));
      for (const std::string& png : pngs) drawn.push_back(ReplaceExtension(png, format));
    }
    all += "unset output\n";
    if (absl::Status s = Write(file, all); !s.ok()) return s;
    if (!options_.plot) return absl::OkStatus();
    if (absl::Status s = RunGnuplot(options_.gnuplot, dir_, file); !s.ok()) return s;
    for (const std::string& figure : drawn) {
      std::error_code ec;
      if (std::filesystem::file_size(dir_ + "/" + figure, ec) == 0 || ec) {
        return absl::InternalError(absl::StrCat("gnuplot did not draw ", dir_, "/", figure));
      }
      files_.push_back(name_ + "/" + figure);
    }
    return absl::OkStatus();
  }

  // Records a file written by someone else into dir().
  void Add(const std::string& file) { files_.push_back(name_ + "/" + file); }

  std::vector<std::string> files() const { return files_; }

 private:
  const ExperimentOptions& options_;
  const std::string name_;
  const std::string dir_;
  std::vector<std::string> files_;
};

// A number as CSV and gnuplot read it ("" for non-finite).
std::string Num(double x);
// "mean ± se" with `digits` decimals.
std::string FormatMeanSe(const MeanSe& m, int digits = 3);

// Appends the CSV rows of one job: one per iteration, then a final row at
// iteration K holding the final test return and rho_K.
void AppendCsvRows(const std::string& experiment, const Variant& variant, const ExperimentJob& job,
                   const JobOutcome& outcome, std::string* csv, double final_v_hat = NAN);
// The runs' CSV (NAME.csv): kCsvHeader, then every job's rows in job order;
// final_v_hat[i], when given, goes into job i's final row.
std::string RunsCsv(const std::string& experiment, const std::vector<Variant>& variants,
                    const std::vector<ExperimentJob>& jobs, const std::vector<JobOutcome>& outcomes,
                    const std::vector<double>& final_v_hat = {});
// A number with its sign and 4 significant digits ("n/a" for NaN).
std::string SignedNum4(double x);

// ------------------------------------------------------------ claims

// The claims as a markdown table (n, mean difference, 95% CI, p, Holm p,
// verdict); DecideClaims must have run.
std::string ClaimsTable(const std::vector<ClaimResult>& claims);
// The claim "a > b" on paired samples (TestClaim, kind kPaper).
ClaimResult Claim(std::string text, const std::vector<double>& a, const std::vector<double>& b);
// "exact grad V vs the paper's form": whether it changes the outcome
// (TestClaim, kind kComparison).
ClaimResult ExactVsPaper(const std::string& label, const std::vector<double>& exact,
                         const std::vector<double>& paper);

// ------------------------------------------------------------ J(eta, tau) of the illustrative task

// Test episodes per point of the J(eta, tau) background (its Monte Carlo
// error is about 0.1 / sqrt(1000) of a return of 10 to 19).
inline constexpr int kGridEpisodes = 1000;

struct Grid {
  std::vector<double> etas, taus;
  std::vector<std::vector<double>> j;  // [eta index][tau index]
};

// J(eta, tau) of the 1-D lq task, each point from `episodes` test episodes.
absl::StatusOr<Grid> LqReturnGrid(double eta_min, double eta_max, double tau_min, double tau_max,
                                  int eta_points, int tau_points, int episodes, int threads,
                                  uint64_t seed);
std::string GridDat(const Grid& grid);
// LqReturnGrid with kGridEpisodes per point, options.grid_threads and the
// experiment's grid seed, written to out's J.dat.
absl::StatusOr<Grid> WriteLqReturnGrid(ExperimentOutput& out, const ExperimentOptions& options,
                                       const std::string& experiment, double eta_min,
                                       double eta_max, double tau_min, double tau_max,
                                       int eta_points, int tau_points);
// gnuplot lines that turn J.dat into contour lines (contours.dat).
std::string ContourPreamble(const std::string& grid_file);
// The start of a plot over the J(eta, tau) background: J.dat as an image
// and its contour lines (ContourPreamble) in grey.
inline constexpr char kGridBackgroundPlot[] =
    "plot 'J.dat' using 1:2:3 with image notitle, 'contours.dat' with lines lc rgb '#606060' "
    "notitle";

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_SUPPORT_H_
