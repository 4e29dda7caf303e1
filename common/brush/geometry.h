// Plane geometry of the brush environment (world coordinates, y up): points
// and brush footprints. Shared by the environment (common/environments/brush.h),
// its shapes (shape.h) and the stroke renderer (experiments/brush_render/render.h).
//
// A footprint is drop-shaped: the convex hull of the disc (centre, radius)
// and the tip Q = centre - kTipFactor * radius * (cos heading, sin heading).
#ifndef RPGPE_COMMON_BRUSH_GEOMETRY_H_
#define RPGPE_COMMON_BRUSH_GEOMETRY_H_

namespace rpgpe::brush {

inline constexpr double kTipFactor = 1.8;

struct Point {
  double x = 0.0;
  double y = 0.0;
};

struct Footprint {
  Point centre;
  double radius = 1.0;   // > 0
  double heading = 0.0;  // psi, radians; the tip trails at heading + pi
};

}  // namespace rpgpe::brush

#endif  // RPGPE_COMMON_BRUSH_GEOMETRY_H_
