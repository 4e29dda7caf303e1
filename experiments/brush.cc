// Fig. 7: learning curves on the brush (sumi-e stroke) task, with the
// strokes the median R-PGPE_OB policy paints (Fig. 8) and a composite
// drawing (Fig. 10's idea).
#include "common/environments/brush.h"

#include <algorithm>
#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/brush/shape.h"
#include "experiments/brush_painting.h"
#include "experiments/brush_render/render.h"
#include "experiments/builtin_shapes.h"
#include "experiments/curves.h"
#include "experiments/experiments.h"

namespace rpgpe {
namespace {

// The composite drawing's shapes: the file $RPGPE_COMPOSITE_SHAPES names,
// or the copy of docs/brush/kanji.shapes built into the binary.
absl::StatusOr<std::vector<brush::StrokeShape>> CompositeShapes() {
  const char* env = std::getenv("RPGPE_COMPOSITE_SHAPES");
  if (env != nullptr && *env != '\0') return brush::LoadShapes(env);
  return brush::ParseShapes(kKanjiShapes);
}

absl::Status RenderBrushExamples(const std::vector<ExperimentJob>& jobs,
                                 const std::vector<JobOutcome>& outcomes, ExperimentOutput& out,
                                 std::string* md) {
  // The R-PGPE_OB run with the median final test return: a representative
  // policy, not the luckiest.
  std::vector<std::pair<double, size_t>> runs;
  for (size_t i = 0; i < jobs.size(); ++i) {
    if (jobs[i].spec.method == Method::kRPgpeOb)
      runs.push_back({outcomes[i].result.test_return, i});
  }
  if (runs.empty()) return absl::OkStatus();
  std::sort(runs.begin(), runs.end());
  const size_t median = runs[runs.size() / 2].second;
  const Eigen::VectorXd theta = outcomes[median].result.dist.eta;
  absl::StatusOr<BrushParams> params =
      BrushParams::FromEnvParams(jobs[median].spec.problem.env.params);
  if (!params.ok()) return params.status();

  PaintOptions paint;
  paint.params = *params;
  paint.render.width = 960;
  paint.render.height = 720;
  absl::StatusOr<Painting> tests = PaintStrokes(theta, brush::TestShapes(), paint);
  if (!tests.ok()) return tests.status();
  if (absl::Status s = brush::WritePng(tests->strokes, out.dir() + "/brush-strokes.png"); !s.ok()) {
    return s;
  }
  out.Add("brush-strokes.png");
  // Fig. 8: one stroke and its trajectory.
  PaintOptions one = paint;
  one.render.width = 720;
  one.render.height = 540;
  absl::StatusOr<Painting> single =
      PaintStrokes(theta, {brush::TestShapes().at(2)}, one);  // oblique-45
  if (!single.ok()) return single.status();
  if (absl::Status s = brush::WritePng(single->strokes, out.dir() + "/brush-stroke.png"); !s.ok()) {
    return s;
  }
  if (absl::Status s = brush::WritePng(single->trajectory, out.dir() + "/brush-trajectory.png");
      !s.ok()) {
    return s;
  }
  out.Add("brush-stroke.png");
  out.Add("brush-trajectory.png");
  absl::StrAppend(
      md, "\nStrokes painted by the median R-PGPE_OB run's policy (eta of run ", jobs[median].run,
      ", final test return ", absl::StrFormat("%.3f", outcomes[median].result.test_return),
      ") on the oblique test strokes, one stroke with its brush trajectory (Fig. 8)",
      ":\n\n![test strokes](@DIR@brush-strokes.png)\n\n",
      "![one stroke](@DIR@brush-stroke.png) ![its trajectory](@DIR@brush-trajectory.png)\n");

  absl::StatusOr<std::vector<brush::StrokeShape>> shapes = CompositeShapes();
  if (!shapes.ok()) return shapes.status();
  PaintOptions composite = paint;
  composite.grid_layout = false;
  composite.render.width = 1000;
  composite.render.height = 520;
  absl::StatusOr<Painting> drawing = PaintStrokes(theta, *shapes, composite);
  if (!drawing.ok()) return drawing.status();
  if (absl::Status s = brush::WritePng(drawing->strokes, out.dir() + "/brush-composite.png");
      !s.ok()) {
    return s;
  }
  out.Add("brush-composite.png");
  absl::StrAppend(md,
                  "\nA composite drawing (Fig. 10's idea): the kanji 木 and 人 from "
                  "docs/brush/kanji.shapes, each stroke painted by the same policy:\n\n"
                  "![composite](@DIR@brush-composite.png)\n");
  return absl::OkStatus();
}

}  // namespace

JobRequest BrushCurvesRequest() {
  JobRequest r = CurvesRequest("brush", /*samples=*/60, /*lambda0=*/1e-6);
  r.horizon = 30;
  r.discount = 0.99;
  r.eta_init = "zero";
  r.initial_tau = 1.0;
  r.test_episodes = 60;
  return r;
}

namespace {

CurvesConfig BrushCurves() {
  CurvesConfig c;
  c.name = "brush";
  c.title = "Fig. 7: sumi-e brush strokes (our reconstruction)";
  c.variants = {kPgpeOb, kRPgpeOb, kRPgpeObExact};
  c.base = BrushCurvesRequest();
  c.claims = {{kRPgpeOb.label, kPgpeOb.label}};
  c.paper_claims_note =
      "Paper (Fig. 7): R-PGPE_OB outperforms PGPE_OB and its updates are more reliable. The "
      "environment is our reconstruction (docs/brush.md), so the returns are not comparable with "
      "the paper's in scale. Test returns are over 60 episodes on the oblique test strokes.\n";
  c.extra = RenderBrushExamples;
  return c;
}

}  // namespace

absl::StatusOr<ExperimentReport> RunBrushCurves(JobRunner& runner, const ExperimentOptions& options,
                                                std::ostream& log) {
  return RunCurves(BrushCurves(), runner, options, log);
}

}  // namespace rpgpe
