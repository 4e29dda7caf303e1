#include "common/brush/shape.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <numbers>
#include <sstream>
#include <utility>

#include "absl/strings/str_cat.h"

namespace rpgpe::brush {
namespace {

constexpr double kPi = std::numbers::pi;

double Dist(Point a, Point b) { return std::hypot(a.x - b.x, a.y - b.y); }

}  // namespace

double WrapAngle(double a) {
  a = std::fmod(a, 2 * kPi);
  if (a <= -kPi) a += 2 * kPi;
  if (a > kPi) a -= 2 * kPi;
  return a;
}

absl::StatusOr<StrokeShape> StrokeShape::Create(std::string name, const std::vector<Point>& centre,
                                                const std::vector<double>& half_widths) {
  const std::string what = absl::StrCat("shape ", name, ": ");
  if (centre.size() != half_widths.size()) {
    return absl::InvalidArgumentError(absl::StrCat(what, "has ", centre.size(), " points but ",
                                                   half_widths.size(), " half-widths"));
  }
  for (size_t i = 0; i < centre.size(); ++i) {
    if (!std::isfinite(centre[i].x) || !std::isfinite(centre[i].y)) {
      return absl::InvalidArgumentError(absl::StrCat(what, "point ", i, " is not finite"));
    }
    if (!(half_widths[i] > 0) || !std::isfinite(half_widths[i])) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, "half-width ", i, " must be finite and > 0, got ", half_widths[i]));
    }
  }
  // Cumulative arc length of the input polyline.
  std::vector<double> s_in = {0.0};
  for (size_t i = 1; i < centre.size(); ++i)
    s_in.push_back(s_in.back() + Dist(centre[i - 1], centre[i]));
  if (centre.size() < 2 || s_in.back() < 1.0) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, "needs at least 2 points spanning a length >= 1"));
  }
  StrokeShape shape;
  shape.name_ = std::move(name);
  shape.length_ = s_in.back();
  const int n = static_cast<int>(std::floor(shape.length_)) + 1;
  size_t seg = 0;
  for (int k = 0; k <= n; ++k) {
    const double s = std::min<double>(k, shape.length_);
    while (seg + 2 < s_in.size() && s_in[seg + 1] < s) ++seg;
    const double span = s_in[seg + 1] - s_in[seg];
    const double t = span > 0 ? std::clamp((s - s_in[seg]) / span, 0.0, 1.0) : 0.0;
    shape.axis_.push_back({centre[seg].x + t * (centre[seg + 1].x - centre[seg].x),
                           centre[seg].y + t * (centre[seg + 1].y - centre[seg].y)});
    shape.width_.push_back(half_widths[seg] + t * (half_widths[seg + 1] - half_widths[seg]));
    shape.s_.push_back(s);
    if (s >= shape.length_) break;
  }
  const int m = shape.size();
  for (int i = 0; i < m; ++i) {
    const int a = std::max(0, i - 1), b = std::min(m - 1, i + 1);
    shape.tangent_.push_back(
        std::atan2(shape.axis_[b].y - shape.axis_[a].y, shape.axis_[b].x - shape.axis_[a].x));
  }
  // Menger curvature of consecutive triples (exact on a circle): signed
  // 2 cross(b - a, c - b) / (|b - a| |c - b| |c - a|). The end points take
  // their neighbours' values.
  shape.curvature_.assign(m, 0.0);
  for (int i = 1; i + 1 < m; ++i) {
    const Point a = shape.axis_[i - 1], b = shape.axis_[i], c = shape.axis_[i + 1];
    const double cross = (b.x - a.x) * (c.y - b.y) - (b.y - a.y) * (c.x - b.x);
    const double denom = Dist(a, b) * Dist(b, c) * Dist(a, c);
    shape.curvature_[i] = denom > 0 ? 2 * cross / denom : 0.0;
  }
  if (m >= 3) {
    shape.curvature_[0] = shape.curvature_[1];
    shape.curvature_[m - 1] = shape.curvature_[m - 2];
  }
  return shape;
}

namespace {
// Index i and fraction t with s in [s_[i], s_[i+1]].
std::pair<int, double> Locate(const std::vector<double>& s_, double s) {
  const int m = static_cast<int>(s_.size());
  if (s <= 0) return {0, 0.0};
  if (s >= s_.back()) return {m - 2, 1.0};
  const int i = std::min(m - 2, static_cast<int>(std::floor(s)));
  const double span = s_[i + 1] - s_[i];
  return {i, span > 0 ? (s - s_[i]) / span : 0.0};
}
}  // namespace

Point StrokeShape::PointAt(double s) const {
  auto [i, t] = Locate(s_, s);
  return {axis_[i].x + t * (axis_[i + 1].x - axis_[i].x),
          axis_[i].y + t * (axis_[i + 1].y - axis_[i].y)};
}

double StrokeShape::HalfWidthAt(double s) const {
  auto [i, t] = Locate(s_, s);
  return width_[i] + t * (width_[i + 1] - width_[i]);
}

double StrokeShape::TangentAt(double s) const {
  auto [i, t] = Locate(s_, s);
  return tangent_[i] + t * WrapAngle(tangent_[i + 1] - tangent_[i]);
}

double StrokeShape::CurvatureAt(double s) const {
  auto [i, t] = Locate(s_, s);
  return curvature_[i] + t * (curvature_[i + 1] - curvature_[i]);
}

StrokeShape::Nearest StrokeShape::NearestAxisPoint(Point p, double s_lo, double s_hi) const {
  s_lo = std::clamp(s_lo, 0.0, length_);
  s_hi = std::clamp(s_hi, s_lo, length_);
  const int m = size();
  const int first = std::clamp(static_cast<int>(std::floor(s_lo)), 0, m - 2);
  const int last = std::clamp(static_cast<int>(std::ceil(s_hi)), first + 1, m - 1);
  Nearest best;
  double best_d2 = std::numeric_limits<double>::infinity();
  for (int i = first; i < last; ++i) {
    const Point a = axis_[i], b = axis_[i + 1];
    const double vx = b.x - a.x, vy = b.y - a.y;
    const double len2 = vx * vx + vy * vy;
    double t = len2 > 0 ? ((p.x - a.x) * vx + (p.y - a.y) * vy) / len2 : 0.0;
    t = std::clamp(t, 0.0, 1.0);
    double s = s_[i] + t * (s_[i + 1] - s_[i]);
    s = std::clamp(s, s_lo, s_hi);
    const Point q = PointAt(s);
    const double d2 = (p.x - q.x) * (p.x - q.x) + (p.y - q.y) * (p.y - q.y);
    if (d2 < best_d2) {
      best_d2 = d2;
      const double theta = TangentAt(s);
      // Left of the tangent: cross(tangent, p - q) > 0.
      const double cross = std::cos(theta) * (p.y - q.y) - std::sin(theta) * (p.x - q.x);
      best = {s, cross >= 0 ? std::sqrt(d2) : -std::sqrt(d2)};
    }
  }
  return best;
}

double StrokeShape::SignedDistance(Point p) const {
  // The region is a union of discs along the axis; with unit spacing and
  // widths that vary slowly, max_i (w_i - |p - M_i|) over the segments'
  // nearest points is the distance to the boundary (exact for constant w).
  double best = -std::numeric_limits<double>::infinity();
  const int m = size();
  for (int i = 0; i + 1 < m; ++i) {
    const Point a = axis_[i], b = axis_[i + 1];
    const double vx = b.x - a.x, vy = b.y - a.y;
    const double len2 = vx * vx + vy * vy;
    const double t =
        len2 > 0 ? std::clamp(((p.x - a.x) * vx + (p.y - a.y) * vy) / len2, 0.0, 1.0) : 0.0;
    const Point q{a.x + t * vx, a.y + t * vy};
    const double w = width_[i] + t * (width_[i + 1] - width_[i]);
    best = std::max(best, w - Dist(p, q));
  }
  return best;
}

std::vector<Point> StrokeShape::Outline(int per_cap) const {
  std::vector<Point> left, right;
  const int m = size();
  for (int i = 0; i < m; ++i) {
    const double nx = -std::sin(tangent_[i]), ny = std::cos(tangent_[i]);
    left.push_back({axis_[i].x + width_[i] * nx, axis_[i].y + width_[i] * ny});
    right.push_back({axis_[i].x - width_[i] * nx, axis_[i].y - width_[i] * ny});
  }
  std::vector<Point> outline = left;
  // End cap: from the left side round the end to the right side.
  for (int k = 1; k < per_cap; ++k) {
    const double a = tangent_[m - 1] + kPi / 2 - kPi * k / per_cap;
    outline.push_back({axis_[m - 1].x + width_[m - 1] * std::cos(a),
                       axis_[m - 1].y + width_[m - 1] * std::sin(a)});
  }
  for (int i = m - 1; i >= 0; --i) outline.push_back(right[i]);
  for (int k = 1; k < per_cap; ++k) {
    const double a = tangent_[0] - kPi / 2 - kPi * k / per_cap;
    outline.push_back({axis_[0].x + width_[0] * std::cos(a), axis_[0].y + width_[0] * std::sin(a)});
  }
  return outline;
}

namespace {

struct Centreline {
  std::vector<Point> points;
  std::vector<double> widths;
};

// A centreline of `length` starting at the origin heading `angle_deg`,
// whose heading changes by curvature(u) (u = s / length) and whose
// half-width is width(u).
template <typename Curv, typename Width>
Centreline Trace(double length, double angle_deg, Curv curvature, Width width) {
  Centreline c;
  double x = 0, y = 0, theta = angle_deg * kPi / 180;
  const int n = static_cast<int>(length);
  for (int k = 0; k <= n; ++k) {
    const double u = static_cast<double>(k) / n;
    c.points.push_back({x, y});
    c.widths.push_back(width(u));
    x += std::cos(theta);
    y += std::sin(theta);
    theta += curvature(u);
  }
  return c;
}

StrokeShape Build(const std::string& name, const Centreline& c) {
  absl::StatusOr<StrokeShape> s = StrokeShape::Create(name, c.points, c.widths);
  return *std::move(s);  // built-in shapes are valid by construction
}

std::vector<StrokeShape> MakeTraining() {
  std::vector<StrokeShape> shapes;
  auto flat = [](double w) { return [w](double) { return w; }; };
  auto taper = [](double w0, double w1) { return [=](double u) { return w0 + (w1 - w0) * u; }; };
  auto none = [](double) { return 0.0; };
  for (double angle : {0.0, 90.0, 180.0, 270.0}) {
    shapes.push_back(Build(absl::StrCat("straight-", angle), Trace(110, angle, none, flat(2.5))));
  }
  for (double angle : {0.0, 120.0, 240.0}) {
    shapes.push_back(
        Build(absl::StrCat("tapered-", angle), Trace(130, angle, none, taper(3.0, 1.2))));
  }
  for (double sign : {1.0, -1.0}) {
    for (double angle : {0.0, 90.0}) {
      // A C-curve turning 120 degrees over 120 units.
      shapes.push_back(
          Build(absl::StrCat(sign > 0 ? "c-left-" : "c-right-", angle),
                Trace(
                    120, angle, [=](double) { return sign * (2.0 * kPi / 3) / 120; }, flat(2.5))));
    }
  }
  for (double sign : {1.0, -1.0}) {
    shapes.push_back(
        Build(absl::StrCat("s-curve-", sign > 0 ? "a" : "b"),
              Trace(
                  140, 30.0 * sign, [=](double u) { return sign * 0.025 * std::cos(2 * kPi * u); },
                  flat(2.5))));
  }
  shapes.push_back(
      Build("tapered-curve", Trace(
                                 120, 200.0, [](double) { return 0.006; }, taper(3.0, 1.0))));
  return shapes;
}

std::vector<StrokeShape> MakeTest() {
  std::vector<StrokeShape> shapes;
  auto taper = [](double w0, double w1) { return [=](double u) { return w0 + (w1 - w0) * u; }; };
  for (double angle : {30.0, 45.0, 60.0}) {
    shapes.push_back(Build(absl::StrCat("oblique-", angle),
                           Trace(
                               120, -angle, [](double) { return 0.0; }, taper(3.0, 1.5))));
    shapes.push_back(Build(absl::StrCat("oblique-curved-", angle),
                           Trace(
                               120, -angle, [](double) { return 0.005; }, taper(2.8, 1.5))));
  }
  return shapes;
}

}  // namespace

const std::vector<StrokeShape>& TrainingShapes() {
  static const auto* shapes = new std::vector<StrokeShape>(MakeTraining());
  return *shapes;
}

const std::vector<StrokeShape>& TestShapes() {
  static const auto* shapes = new std::vector<StrokeShape>(MakeTest());
  return *shapes;
}

absl::StatusOr<std::vector<StrokeShape>> ParseShapes(const std::string& text) {
  std::vector<StrokeShape> shapes;
  std::istringstream in(text);
  std::string line;
  int line_number = 0;
  std::string name;
  bool open = false;
  std::vector<Point> points;
  std::vector<double> widths;
  while (std::getline(in, line)) {
    ++line_number;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    std::istringstream words(line);
    std::string first;
    if (!(words >> first)) continue;
    const std::string where = absl::StrCat("shapes line ", line_number, ": ");
    if (first == "shape") {
      if (open) return absl::InvalidArgumentError(where + "'shape' before 'end'");
      if (!(words >> name)) return absl::InvalidArgumentError(where + "'shape' needs a name");
      open = true;
      points.clear();
      widths.clear();
    } else if (first == "end") {
      if (!open) return absl::InvalidArgumentError(where + "'end' without 'shape'");
      absl::StatusOr<StrokeShape> shape = StrokeShape::Create(name, points, widths);
      if (!shape.ok())
        return absl::InvalidArgumentError(where + std::string(shape.status().message()));
      shapes.push_back(*std::move(shape));
      open = false;
    } else {
      if (!open) return absl::InvalidArgumentError(where + "a point outside 'shape' ... 'end'");
      std::istringstream numbers(line);
      double x, y, w;
      std::string extra;
      if (!(numbers >> x >> y >> w) || (numbers >> extra)) {
        return absl::InvalidArgumentError(where + "expected 'x y half_width'");
      }
      points.push_back({x, y});
      widths.push_back(w);
    }
  }
  if (open)
    return absl::InvalidArgumentError(absl::StrCat("shapes: shape ", name, " has no 'end'"));
  if (shapes.empty()) return absl::InvalidArgumentError("shapes: no shape in the input");
  return shapes;
}

absl::StatusOr<std::vector<StrokeShape>> LoadShapes(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("shapes file '", path, "' cannot be read"));
  std::stringstream text;
  text << in.rdbuf();
  absl::StatusOr<std::vector<StrokeShape>> shapes = ParseShapes(text.str());
  if (!shapes.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", shapes.status().message()));
  }
  return shapes;
}

}  // namespace rpgpe::brush
