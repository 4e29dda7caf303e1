// Stroke rendering for the brush environment (sumi-e strokes, paper 4.3).
//
// A stroke is a sequence of brush footprints in world coordinates (the
// brush environment's frame, y up). Each footprint is drop-shaped: the
// convex hull of the disc (centre, radius) and the tip
//   Q = centre - kTipFactor * radius * (cos heading, sin heading).
// RenderStrokes interpolates footprints along the path (several stamps per
// radius), stamps them with a procedural bristle texture (bristles with
// their own ink load, so strokes dry out and turn hollow as ink runs out) and
// composites the ink colour over the paper colour. Everything is a pure
// function of the inputs and options (texture_seed included): the same
// strokes give the same pixels, bit for bit.
//
// Canvas transform: world points are mapped to pixels by a uniform scale and
// offset that fits the bounding box of everything drawn (with `margin`),
// unless `scale` > 0 is given, in which case world (origin_x, origin_y) maps
// to the canvas's bottom-left corner. Pixel rows go top to bottom.
#ifndef RPGPE_EXPERIMENTS_BRUSH_RENDER_RENDER_H_
#define RPGPE_EXPERIMENTS_BRUSH_RENDER_RENDER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/brush/geometry.h"

namespace rpgpe::brush {

struct Rgb {
  uint8_t r = 0, g = 0, b = 0;
};

struct Image {
  int width = 0;
  int height = 0;
  std::vector<uint8_t> rgb;  // width * height * 3, row-major from the top row
};

struct RenderOptions {
  int width = 640;   // pixels, in [16, 8192]
  int height = 480;  // pixels, in [16, 8192]
  Rgb ink{24, 22, 20};
  Rgb paper{250, 246, 236};
  int bristles = 48;                      // texture: number of bristles, in [1, 1000]
  uint64_t texture_seed = 1;              // bristle layout and ink loads
  double stamps_per_radius = 4.0;         // interpolation density, > 0
  double ink_per_stamp = 0.004;           // fraction of a bristle's load used per stamp, >= 0
  double margin = 0.06;                   // auto-fit margin, fraction of the canvas
  double scale = 0.0;                     // > 0: pixels per world unit (no auto-fit)
  double origin_x = 0.0, origin_y = 0.0;  // with scale: world point at bottom-left
};

// InvalidArgument naming the option when one is out of range.
absl::Status ValidateRenderOptions(const RenderOptions& options);

// Paints every stroke (one texture per stroke, seeded from texture_seed and
// the stroke's index). Empty strokes are skipped. REQUIRES: valid options.
Image RenderStrokes(const std::vector<std::vector<Footprint>>& strokes,
                    const RenderOptions& options);

// The trajectory picture (paper Fig. 8(b)): each outline as a closed polygon
// in grey, each footprint as a circle outline, the centres joined by a line,
// on the paper colour. REQUIRES: valid options.
Image RenderTrajectory(const std::vector<std::vector<Point>>& outlines,
                       const std::vector<Footprint>& footprints, const RenderOptions& options);
// The same for several strokes, each with its own centre line.
Image RenderTrajectories(const std::vector<std::vector<Point>>& outlines,
                         const std::vector<std::vector<Footprint>>& strokes,
                         const RenderOptions& options);

// 64-bit FNV-1a over width, height and pixels.
uint64_t ImageHash(const Image& image);

// Writes an 8-bit RGB PNG. InvalidArgument for an empty image, DataLoss
// naming the path when it cannot be written.
absl::Status WritePng(const Image& image, const std::string& path);

}  // namespace rpgpe::brush

#endif  // RPGPE_EXPERIMENTS_BRUSH_RENDER_RENDER_H_
