// Painting with a learned brush policy: runs the deterministic policy theta
// (usually a finished job's eta) on each shape (common/environments/brush.h)
// and renders the strokes (experiments/brush_render/render.h) and the brush trajectory
// over the shape outlines (the paper's Fig. 8).
#ifndef RPGPE_EXPERIMENTS_BRUSH_PAINTING_H_
#define RPGPE_EXPERIMENTS_BRUSH_PAINTING_H_

#include <Eigen/Core>
#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "common/brush/shape.h"
#include "common/environments/brush.h"
#include "experiments/brush_render/render.h"

namespace rpgpe {

struct PaintOptions {
  brush::RenderOptions render;
  BrushParams params;       // the environment's parameters (a job's env params)
  int max_steps = 400;      // per stroke; the stroke also ends at the end of its axis
  uint64_t seed = 1;        // start-pose perturbation
  bool grid_layout = true;  // tile the shapes side by side; false: keep their coordinates
};

struct Painting {
  brush::Image strokes;
  brush::Image trajectory;
  std::vector<double> rewards;  // summed reward per stroke
  std::vector<std::vector<brush::Footprint>> footprints;
};

// InvalidArgument for bad render options, an empty shape list, or a theta
// that is not a brush policy's (d = 21 for the default linear policy).
absl::StatusOr<Painting> PaintStrokes(const Eigen::VectorXd& theta,
                                      const std::vector<brush::StrokeShape>& shapes,
                                      const PaintOptions& options);

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_BRUSH_PAINTING_H_
