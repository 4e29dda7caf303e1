#include "experiments/brush_painting.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

#include "absl/strings/str_cat.h"
#include "common/policy.h"

namespace rpgpe {
namespace {

struct Box {
  double x0 = std::numeric_limits<double>::infinity(), y0 = x0;
  double x1 = -std::numeric_limits<double>::infinity(), y1 = x1;
  void Add(brush::Point p) {
    x0 = std::min(x0, p.x), y0 = std::min(y0, p.y);
    x1 = std::max(x1, p.x), y1 = std::max(y1, p.y);
  }
};

// `shape` moved by (dx, dy).
absl::StatusOr<brush::StrokeShape> Translated(const brush::StrokeShape& shape, double dx,
                                              double dy) {
  std::vector<brush::Point> points;
  std::vector<double> widths;
  for (int i = 0; i < shape.size(); ++i) {
    const brush::Point p = shape.axis()[i];
    points.push_back({p.x + dx, p.y + dy});
    widths.push_back(shape.HalfWidthAt(std::min<double>(i, shape.length())));
  }
  return brush::StrokeShape::Create(shape.name(), points, widths);
}

}  // namespace

absl::StatusOr<Painting> PaintStrokes(const Eigen::VectorXd& theta,
                                      const std::vector<brush::StrokeShape>& shapes,
                                      const PaintOptions& options) {
  if (absl::Status s = brush::ValidateRenderOptions(options.render); !s.ok()) return s;
  if (shapes.empty()) return absl::InvalidArgumentError("shapes: none to paint");
  if (options.max_steps < 1 || options.max_steps > 100000) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_steps: must be in [1, 100000], got ", options.max_steps));
  }
  absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(PolicySpec{}, "brush");
  if (!policy.ok()) return policy.status();

  // Lay the shapes out: a grid of equal cells (each shape centred in its
  // cell), or as given.
  std::vector<brush::StrokeShape> placed;
  if (options.grid_layout && shapes.size() > 1) {
    double cell_w = 0, cell_h = 0;
    std::vector<Box> boxes;
    for (const brush::StrokeShape& s : shapes) {
      Box box;
      for (const brush::Point& p : s.Outline()) box.Add(p);
      boxes.push_back(box);
      cell_w = std::max(cell_w, box.x1 - box.x0);
      cell_h = std::max(cell_h, box.y1 - box.y0);
    }
    cell_w *= 1.15, cell_h *= 1.15;
    const int cols = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(shapes.size()))));
    for (size_t i = 0; i < shapes.size(); ++i) {
      const int col = static_cast<int>(i) % cols, row = static_cast<int>(i) / cols;
      const double cx = col * cell_w + cell_w / 2, cy = -row * cell_h - cell_h / 2;
      const Box& b = boxes[i];
      absl::StatusOr<brush::StrokeShape> t =
          Translated(shapes[i], cx - (b.x0 + b.x1) / 2, cy - (b.y0 + b.y1) / 2);
      if (!t.ok()) return t.status();
      placed.push_back(*std::move(t));
    }
  } else {
    placed = shapes;
  }

  Painting painting;
  std::vector<brush::Footprint> all;
  std::vector<std::vector<brush::Point>> outlines;
  for (const brush::StrokeShape& shape : placed) {
    double reward = 0;
    absl::StatusOr<std::vector<brush::Footprint>> stroke = DrawStroke(
        options.params, shape, **policy, theta, options.max_steps, options.seed, &reward);
    if (!stroke.ok()) return stroke.status();
    painting.rewards.push_back(reward);
    all.insert(all.end(), stroke->begin(), stroke->end());
    painting.footprints.push_back(*std::move(stroke));
    outlines.push_back(shape.Outline());
  }
  // Both pictures share one transform, fitted to the outlines, so the
  // strokes sit where their shapes are.
  brush::RenderOptions render = options.render;
  if (render.scale <= 0) {
    Box box;
    for (const auto& outline : outlines) {
      for (const brush::Point& p : outline) box.Add(p);
    }
    for (const brush::Footprint& f : all) {
      box.Add(
          {f.centre.x - brush::kTipFactor * f.radius, f.centre.y - brush::kTipFactor * f.radius});
      box.Add(
          {f.centre.x + brush::kTipFactor * f.radius, f.centre.y + brush::kTipFactor * f.radius});
    }
    const double usable_w = render.width * (1 - 2 * render.margin);
    const double usable_h = render.height * (1 - 2 * render.margin);
    render.scale = std::min(usable_w / std::max(1e-9, box.x1 - box.x0),
                            usable_h / std::max(1e-9, box.y1 - box.y0));
    render.origin_x = (box.x0 + box.x1) / 2 - render.width / (2 * render.scale);
    render.origin_y = (box.y0 + box.y1) / 2 - render.height / (2 * render.scale);
  }
  painting.strokes = brush::RenderStrokes(painting.footprints, render);
  painting.trajectory = brush::RenderTrajectories(outlines, painting.footprints, render);
  return painting;
}

}  // namespace rpgpe
