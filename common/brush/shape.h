// Stroke shapes for the brush environment [a reconstruction: the paper's
// shapes are not public; see docs/brush.md].
//
// A shape is a medial axis M (a polyline resampled to unit spacing, arc
// length s in [0, L]) with a half-width profile w(s). The region is the
// union of the discs of radius w(s) centred on M(s): its boundary is
// M(s) +- w(s) n(s) with round end caps, and M is its medial axis.
#ifndef RPGPE_COMMON_BRUSH_SHAPE_H_
#define RPGPE_COMMON_BRUSH_SHAPE_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/brush/geometry.h"

namespace rpgpe::brush {

class StrokeShape {
 public:
  // Resamples the centreline (>= 2 distinct points, finite) to unit
  // spacing, interpolating half-widths (each > 0). InvalidArgument naming
  // `shape NAME` and the problem otherwise.
  static absl::StatusOr<StrokeShape> Create(std::string name, const std::vector<Point>& centre,
                                            const std::vector<double>& half_widths);

  const std::string& name() const { return name_; }
  double length() const { return length_; }  // L
  int size() const { return static_cast<int>(axis_.size()); }
  const std::vector<Point>& axis() const { return axis_; }

  // Values at arc length s (clamped to [0, L]), linearly interpolated.
  Point PointAt(double s) const;
  double HalfWidthAt(double s) const;
  double TangentAt(double s) const;    // direction of increasing s, radians
  double CurvatureAt(double s) const;  // signed: > 0 turning left (counter-clockwise)

  // The axis point nearest to p among arc lengths in [s_lo, s_hi] (clamped
  // to [0, L]): its arc length, and the signed distance from it to p,
  // positive on the left of the tangent.
  struct Nearest {
    double s = 0.0;
    double offset = 0.0;
  };
  Nearest NearestAxisPoint(Point p, double s_lo, double s_hi) const;
  Nearest NearestAxisPoint(Point p) const { return NearestAxisPoint(p, 0.0, length_); }

  // Signed distance from p to the boundary: > 0 inside, < 0 outside.
  double SignedDistance(Point p) const;

  // The boundary as a closed polygon (for drawing), `per_cap` points per
  // end cap.
  std::vector<Point> Outline(int per_cap = 12) const;

 private:
  StrokeShape() = default;

  std::string name_;
  std::vector<Point> axis_;        // unit spacing (the last segment may be shorter)
  std::vector<double> s_;          // arc length of each axis point
  std::vector<double> width_;      // half-width at each axis point
  std::vector<double> tangent_;    // per axis point, radians
  std::vector<double> curvature_;  // per axis point
  double length_ = 0.0;
};

// The built-in training library (straight, C-curves, S-curves, tapered, at
// several orientations and lengths) and test set (oblique strokes at 30 to
// 60 degrees, straight and curved, tapered).
const std::vector<StrokeShape>& TrainingShapes();
const std::vector<StrokeShape>& TestShapes();

// Parses the text shape format (docs/brush.md):
//   # comment
//   shape NAME
//   x y half_width      (one line per centreline point, >= 2)
//   end
// InvalidArgument naming the line for malformed input.
absl::StatusOr<std::vector<StrokeShape>> ParseShapes(const std::string& text);
absl::StatusOr<std::vector<StrokeShape>> LoadShapes(const std::string& path);

// wrap(a) in (-pi, pi].
double WrapAngle(double a);

}  // namespace rpgpe::brush

#endif  // RPGPE_COMMON_BRUSH_SHAPE_H_
