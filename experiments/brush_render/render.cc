// Stroke renderer (see render.h for the contract).
//
// Model. A stroke is stamped at interpolated footprints; each stamp is the
// drop shape (convex hull of the disc and the tip Q). The ink inside a stamp
// comes from `bristles` bristles laid across the brush: bristle b runs on a
// track parallel to the heading at across offset u_b * radius (u_b in [-1, 1],
// stratified with jitter so many bristles cover the brush solidly), is
// thickness_b / bristles radii wide, and touches the paper only over the drop
// shape shrunk along the heading by its inset e_b in [0, kMaxAlongInset]
// (front at (1 - e_b) r, tip at (1 - e_b) kTipFactor r), so stroke ends are
// ragged and ink never leaves the drop shape. Each bristle starts with an ink
// load in [kMinLoad, 1]; every stamp takes ink_per_stamp off every bristle's
// load, so bristles with little ink dry first and long strokes turn hollow and
// streaky.
//
// A stamp's opacity at a pixel is 1 - prod_b (1 - shape_b * track_b * ink_b),
// ink_b = min(1, kInkGain * load_b), over the bristles whose track reaches the
// pixel (shape_b and track_b are coverages with a 1-pixel smooth edge). Within
// a stroke a pixel keeps the maximum opacity over its stamps (so the density
// barely depends on stamps_per_radius); strokes combine as
// d = 1 - (1 - d) (1 - d_stroke). Finally colour = paper + (ink - paper) * d.
//
// Determinism: all arithmetic is in doubles, in a fixed order, with no global
// state; the texture comes from splitmix64 seeded with texture_seed and the
// stroke index.
#include "experiments/brush_render/render.h"

#include <png.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <csetjmp>
#include <cstdio>
#include <cstring>
#include <limits>
#include <numbers>

#include "absl/strings/str_cat.h"

namespace rpgpe::brush {
namespace {

// ---------------------------------------------------------------------------
// Options.

constexpr int kMinSize = 16;
constexpr int kMaxSize = 8192;
constexpr int kMinBristles = 1;
constexpr int kMaxBristles = 1000;
constexpr double kMaxMargin = 0.45;

// Texture constants.
constexpr double kMinLoad = 0.45;                 // initial bristle load in [kMinLoad, 1]
constexpr double kInkGain = 1.4;                  // opacity = min(1, kInkGain * load): wet is solid
constexpr double kMinThickness = 0.6;             // bristle width, in units of the spacing 2/n
constexpr double kMaxThickness = 1.2;             //   (a thickness of 1 tiles the brush exactly)
constexpr double kAcrossJitter = 0.35;            // of the bristle spacing, each way
constexpr double kMaxAlongInset = 0.12;           // of the shape's along extent
constexpr int64_t kMaxStampsPerSegment = 100000;  // guard against absurd inputs

// Trajectory picture.
constexpr Rgb kOutlineColour{140, 140, 140};
constexpr Rgb kCentreColour{200, 40, 40};
constexpr double kOutlineHalfWidth = 0.75;  // pixels
constexpr double kCircleHalfWidth = 0.5;
constexpr double kCentreLineHalfWidth = 0.75;
constexpr double kCentreDotRadius = 2.0;

absl::Status RangeError(const char* field, int lo, int hi, int got) {
  return absl::InvalidArgumentError(
      absl::StrCat("render.", field, ": must be in [", lo, ", ", hi, "], got ", got));
}

// ---------------------------------------------------------------------------
// Canvas transform: pixel x = (wx - x0) * scale, pixel y = height - (wy - y0) *
// scale, so (x0, y0) is the world point at the canvas's bottom-left corner.
// Pixel (i, j) has its centre at (i + 0.5, j + 0.5).

struct Transform {
  double scale = 1.0;
  double x0 = 0.0;
  double y0 = 0.0;
  double height = 0.0;

  double PixelX(double wx) const { return (wx - x0) * scale; }
  double PixelY(double wy) const { return height - (wy - y0) * scale; }
};

struct Bounds {
  double min_x = std::numeric_limits<double>::infinity();
  double min_y = std::numeric_limits<double>::infinity();
  double max_x = -std::numeric_limits<double>::infinity();
  double max_y = -std::numeric_limits<double>::infinity();

  bool Empty() const { return !(min_x <= max_x && min_y <= max_y); }
  void Add(double x, double y) {
    if (!std::isfinite(x) || !std::isfinite(y)) return;
    min_x = std::min(min_x, x);
    min_y = std::min(min_y, y);
    max_x = std::max(max_x, x);
    max_y = std::max(max_y, y);
  }
};

bool Finite(const Point& p) { return std::isfinite(p.x) && std::isfinite(p.y); }

bool UsableFootprint(const Footprint& f) {
  return Finite(f.centre) && std::isfinite(f.radius) && f.radius > 0.0 && std::isfinite(f.heading);
}

Transform MakeTransform(const Bounds& bounds, const RenderOptions& options) {
  Transform t;
  t.height = options.height;
  if (options.scale > 0.0) {
    t.scale = options.scale;
    t.x0 = options.origin_x;
    t.y0 = options.origin_y;
    return t;
  }
  if (bounds.Empty()) return t;  // nothing drawn; any transform will do
  const double avail_w = options.width * (1.0 - 2.0 * options.margin);
  const double avail_h = options.height * (1.0 - 2.0 * options.margin);
  const double w = bounds.max_x - bounds.min_x;
  const double h = bounds.max_y - bounds.min_y;
  double scale = std::numeric_limits<double>::infinity();
  if (w > 0.0) scale = std::min(scale, avail_w / w);
  if (h > 0.0) scale = std::min(scale, avail_h / h);
  if (!(scale > 0.0) || !std::isfinite(scale)) scale = 1.0;  // a point, or overflow
  const double cx = 0.5 * bounds.min_x + 0.5 * bounds.max_x;
  const double cy = 0.5 * bounds.min_y + 0.5 * bounds.max_y;
  t.scale = scale;
  t.x0 = cx - 0.5 * options.width / scale;
  t.y0 = cy - 0.5 * options.height / scale;
  return t;
}

// Pixels whose centres can lie in [lo, hi] (pixel coordinates), clipped to
// [0, n): returns [*first, *last) (empty when *first >= *last).
void PixelRange(double lo, double hi, int n, int* first, int* last) {
  *first = 0;
  *last = 0;
  if (!(lo <= hi)) return;  // also rejects NaN
  const double clo = std::clamp(lo - 0.5, 0.0, static_cast<double>(n));
  const double chi = std::clamp(hi - 0.5, -1.0, static_cast<double>(n));
  *first = static_cast<int>(std::ceil(clo));
  *last = static_cast<int>(std::floor(chi)) + 1;
  *last = std::min(*last, n);
}

// ---------------------------------------------------------------------------
// Drop shape signed distance (pixels). The shape is the convex hull of the
// disc of radius r at the origin and the point Q = (-kTipFactor r, 0) in the
// footprint frame (along = heading direction, across = to its left); this is
// the "uneven capsule" distance with radii r and 0.

struct DropShape {
  double b = 1.0 / kTipFactor;                                  // sin of the edge's slope
  double a = std::sqrt(1.0 - 1.0 / (kTipFactor * kTipFactor));  // cos of it

  double Sdf(double along, double across_abs, double r) const {
    const double x = across_abs;
    const double y = -along;  // towards the tip
    const double h = kTipFactor * r;
    const double k = -b * x + a * y;
    if (k < 0.0) return std::sqrt(x * x + y * y) - r;
    if (k > a * h) return std::sqrt(x * x + (y - h) * (y - h));
    return x * a + y * b - r;
  }
};

// ---------------------------------------------------------------------------
// Texture.

// splitmix64 (Steele, Lea & Flood 2014).
class SplitMix64 {
 public:
  explicit SplitMix64(uint64_t seed) : state_(seed) {}
  uint64_t Next() {
    uint64_t z = (state_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  // Uniform in [0, 1), 53 bits.
  double Uniform() { return static_cast<double>(Next() >> 11) * 0x1.0p-53; }

 private:
  uint64_t state_;
};

struct Bristles {
  std::vector<double> across;      // u_b in [-1, 1], non-decreasing
  std::vector<double> half_width;  // in radii
  std::vector<double> inv_inset;   // 1 / (1 - along inset): along stretch of the shape
  std::vector<double> load;        // remaining ink in [0, 1]
  double max_half_width = 0.0;
};

Bristles MakeBristles(int n, uint64_t texture_seed, uint64_t stroke_index) {
  SplitMix64 seeder(texture_seed);
  const uint64_t base = seeder.Next();
  SplitMix64 rng(base ^ SplitMix64(stroke_index).Next());
  Bristles br;
  br.across.resize(n);
  br.half_width.resize(n);
  br.inv_inset.resize(n);
  br.load.resize(n);
  const double spacing = 2.0 / n;
  for (int b = 0; b < n; ++b) {
    const double jitter = (2.0 * rng.Uniform() - 1.0) * kAcrossJitter;
    const double thickness = kMinThickness + (kMaxThickness - kMinThickness) * rng.Uniform();
    const double load = kMinLoad + (1.0 - kMinLoad) * rng.Uniform();
    const double inset = kMaxAlongInset * rng.Uniform();
    // Stratified: bristle b stays in its own slot, so `across` is sorted.
    br.across[b] = std::clamp(-1.0 + spacing * (b + 0.5 + jitter), -1.0, 1.0);
    br.half_width[b] = 0.5 * thickness * spacing;
    br.inv_inset[b] = 1.0 / (1.0 - inset);
    br.load[b] = load;
    br.max_half_width = std::max(br.max_half_width, br.half_width[b]);
  }
  return br;
}

// ---------------------------------------------------------------------------
// Stroke painting.

struct PixelBox {
  int x0 = std::numeric_limits<int>::max();
  int y0 = std::numeric_limits<int>::max();
  int x1 = 0;  // exclusive
  int y1 = 0;
  bool Empty() const { return x0 >= x1 || y0 >= y1; }
  void Add(int ax0, int ay0, int ax1, int ay1) {
    x0 = std::min(x0, ax0);
    y0 = std::min(y0, ay0);
    x1 = std::max(x1, ax1);
    y1 = std::max(y1, ay1);
  }
};

// One stamp of the drop shape at (cx, cy) pixels, radius r_px, heading psi,
// with the bristles' current loads, into `stroke` (max over stamps).
void Stamp(double cx, double cy, double r_px, double psi, const Bristles& br,
           const DropShape& shape, int width, int height, std::vector<double>* stroke,
           PixelBox* touched) {
  if (!(r_px > 1e-6)) return;
  const double ch = std::cos(psi);
  const double sh = std::sin(psi);
  // Bounding box of the disc and the tip, plus one pixel for anti-aliasing.
  const double qx = cx - kTipFactor * r_px * ch;
  const double qy = cy + kTipFactor * r_px * sh;  // pixel y points down
  int i0, i1, j0, j1;
  PixelRange(std::min(cx - r_px, qx) - 1.0, std::max(cx + r_px, qx) + 1.0, width, &i0, &i1);
  PixelRange(std::min(cy - r_px, qy) - 1.0, std::max(cy + r_px, qy) + 1.0, height, &j0, &j1);
  if (i0 >= i1 || j0 >= j1) return;
  touched->Add(i0, j0, i1, j1);

  const int n = static_cast<int>(br.across.size());
  const double reach = br.max_half_width * r_px + 0.5;  // pixels
  const double inv_r = 1.0 / r_px;
  for (int j = j0; j < j1; ++j) {
    const double dy = cy - (j + 0.5);  // world-up offset
    double* row = stroke->data() + static_cast<size_t>(j) * width;
    for (int i = i0; i < i1; ++i) {
      const double dx = (i + 0.5) - cx;
      const double along = dx * ch + dy * sh;
      const double across = -dx * sh + dy * ch;
      const double across_abs = std::abs(across);
      if (shape.Sdf(along, across_abs, r_px) >= 0.5) continue;  // outside (with AA)
      // Bristles whose track can reach this pixel: |across - u_b r| < reach.
      const auto first =
          std::lower_bound(br.across.begin(), br.across.end(), (across - reach) * inv_r);
      double keep = 1.0;  // prod (1 - deposit)
      for (int b = static_cast<int>(first - br.across.begin()); b < n; ++b) {
        const double offset = across - br.across[b] * r_px;
        if (-offset > reach) break;  // sorted: every later bristle is further away
        const double load = br.load[b];
        if (load <= 0.0) continue;
        const double track = std::min(1.0, br.half_width[b] * r_px + 0.5 - std::abs(offset));
        if (track <= 0.0) continue;
        const double cover =
            std::clamp(0.5 - shape.Sdf(along * br.inv_inset[b], across_abs, r_px), 0.0, 1.0);
        if (cover <= 0.0) continue;
        keep *= 1.0 - cover * track * std::min(1.0, kInkGain * load);
      }
      const double opacity = 1.0 - keep;
      if (opacity > row[i]) row[i] = opacity;
    }
  }
}

// Paints one stroke into `stroke` (zero on entry; only `touched` is written).
void PaintStroke(const std::vector<Footprint>& raw, uint64_t stroke_index, const Transform& tf,
                 const RenderOptions& options, const DropShape& shape, std::vector<double>* stroke,
                 PixelBox* touched) {
  std::vector<Footprint> fps;
  fps.reserve(raw.size());
  for (const Footprint& f : raw) {
    if (UsableFootprint(f)) fps.push_back(f);
  }
  if (fps.empty()) return;
  Bristles br = MakeBristles(options.bristles, options.texture_seed, stroke_index);
  const double scale = tf.scale;
  const double ink_per_stamp = options.ink_per_stamp;
  bool dry = false;
  auto stamp = [&](const Point& c, double r, double psi) {
    if (dry) return;
    Stamp(tf.PixelX(c.x), tf.PixelY(c.y), r * scale, psi, br, shape, options.width, options.height,
          stroke, touched);
    if (ink_per_stamp > 0.0) {
      bool any = false;
      for (double& load : br.load) {
        load = std::max(0.0, load - ink_per_stamp);
        any = any || load > 0.0;
      }
      dry = !any;
    }
  };
  for (size_t k = 0; k + 1 < fps.size(); ++k) {
    const Footprint& f0 = fps[k];
    const Footprint& f1 = fps[k + 1];
    const double ddx = f1.centre.x - f0.centre.x;
    const double ddy = f1.centre.y - f0.centre.y;
    const double travel = std::sqrt(ddx * ddx + ddy * ddy);
    const double mean_r = 0.5 * f0.radius + 0.5 * f1.radius;
    const double want = std::ceil(travel / mean_r * options.stamps_per_radius);
    int64_t steps = 1;
    if (want > 1.0) {
      steps = want < static_cast<double>(kMaxStampsPerSegment) ? static_cast<int64_t>(want)
                                                               : kMaxStampsPerSegment;
    }
    const double dpsi = std::remainder(f1.heading - f0.heading, 2.0 * std::numbers::pi);
    for (int64_t s = 0; s < steps; ++s) {
      const double t = static_cast<double>(s) / static_cast<double>(steps);
      const Point c{f0.centre.x + t * ddx, f0.centre.y + t * ddy};
      stamp(c, f0.radius + t * (f1.radius - f0.radius), f0.heading + t * dpsi);
    }
  }
  stamp(fps.back().centre, fps.back().radius, fps.back().heading);
}

uint8_t Quantize(double v) {
  return static_cast<uint8_t>(std::clamp(std::floor(v + 0.5), 0.0, 255.0));
}

// ---------------------------------------------------------------------------
// Trajectory picture: coverage layers composited over a double-valued canvas.

class Layer {
 public:
  Layer(int width, int height)
      : width_(width), height_(height), cover_(static_cast<size_t>(width) * height, 0.0) {}

  // Thick segment (half-width hw pixels, 1-pixel smooth edge).
  void Segment(double ax, double ay, double bx, double by, double hw) {
    const double ext = hw + 1.0;
    int i0, i1, j0, j1;
    PixelRange(std::min(ax, bx) - ext, std::max(ax, bx) + ext, width_, &i0, &i1);
    PixelRange(std::min(ay, by) - ext, std::max(ay, by) + ext, height_, &j0, &j1);
    const double vx = bx - ax;
    const double vy = by - ay;
    const double len2 = vx * vx + vy * vy;
    for (int j = j0; j < j1; ++j) {
      for (int i = i0; i < i1; ++i) {
        const double px = (i + 0.5) - ax;
        const double py = (j + 0.5) - ay;
        double t = len2 > 0.0 ? (px * vx + py * vy) / len2 : 0.0;
        t = std::clamp(t, 0.0, 1.0);
        const double ex = px - t * vx;
        const double ey = py - t * vy;
        Put(i, j, hw + 0.5 - std::sqrt(ex * ex + ey * ey));
      }
    }
  }

  // Circle outline of radius r (pixels), half-width hw.
  void Ring(double cx, double cy, double r, double hw) {
    PutAround(cx, cy, r + hw + 1.0, [&](double d) { return hw + 0.5 - std::abs(d - r); });
  }

  // Filled disc of radius r (pixels).
  void Dot(double cx, double cy, double r) {
    PutAround(cx, cy, r + 1.0, [&](double d) { return r + 0.5 - d; });
  }

  // Put(i, j, coverage(d)) for every pixel (i, j) of the square of
  // half-side `ext` around (cx, cy), d the distance of its centre from
  // (cx, cy).
  template <typename Coverage>
  void PutAround(double cx, double cy, double ext, Coverage coverage) {
    int i0, i1, j0, j1;
    PixelRange(cx - ext, cx + ext, width_, &i0, &i1);
    PixelRange(cy - ext, cy + ext, height_, &j0, &j1);
    for (int j = j0; j < j1; ++j) {
      for (int i = i0; i < i1; ++i) {
        const double dx = (i + 0.5) - cx;
        const double dy = (j + 0.5) - cy;
        Put(i, j, coverage(std::sqrt(dx * dx + dy * dy)));
      }
    }
  }

  // canvas (3 doubles per pixel) += (colour - canvas) * coverage.
  void CompositeOnto(Rgb colour, std::vector<double>* canvas) const {
    const double col[3] = {static_cast<double>(colour.r), static_cast<double>(colour.g),
                           static_cast<double>(colour.b)};
    for (size_t p = 0; p < cover_.size(); ++p) {
      const double a = cover_[p];
      if (a <= 0.0) continue;
      for (int c = 0; c < 3; ++c) {
        double& v = (*canvas)[3 * p + c];
        v += (col[c] - v) * a;
      }
    }
  }

 private:
  void Put(int i, int j, double coverage) {
    if (coverage <= 0.0) return;
    double& dst = cover_[static_cast<size_t>(j) * width_ + i];
    dst = std::max(dst, std::min(coverage, 1.0));
  }

  int width_;
  int height_;
  std::vector<double> cover_;
};

// ---------------------------------------------------------------------------
// PNG.

struct PngErrorState {
  char message[256] = "unknown libpng error";
};

void PngError(png_structp png, png_const_charp message) {
  auto* state = static_cast<PngErrorState*>(png_get_error_ptr(png));
  std::snprintf(state->message, sizeof(state->message), "%s", message);
  png_longjmp(png, 1);
}

void PngWarning(png_structp, png_const_charp) {}

void WriteRows(png_structp png, const Image& image) {
  const size_t stride = static_cast<size_t>(image.width) * 3;
  for (int y = 0; y < image.height; ++y) {
    png_write_row(png, image.rgb.data() + stride * static_cast<size_t>(y));
  }
}

// C-style on purpose: no C++ object with a destructor lives across setjmp.
bool WritePngStream(FILE* file, const Image& image, PngErrorState* error) {
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, error, PngError, PngWarning);
  if (png == nullptr) {
    std::snprintf(error->message, sizeof(error->message), "png_create_write_struct failed");
    return false;
  }
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_write_struct(&png, nullptr);
    std::snprintf(error->message, sizeof(error->message), "png_create_info_struct failed");
    return false;
  }
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return false;
  }
  png_init_io(png, file);
  png_set_IHDR(png, info, static_cast<png_uint_32>(image.width),
               static_cast<png_uint_32>(image.height), 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  WriteRows(png, image);
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return true;
}

}  // namespace

absl::Status ValidateRenderOptions(const RenderOptions& o) {
  if (o.width < kMinSize || o.width > kMaxSize) {
    return RangeError("width", kMinSize, kMaxSize, o.width);
  }
  if (o.height < kMinSize || o.height > kMaxSize) {
    return RangeError("height", kMinSize, kMaxSize, o.height);
  }
  if (o.bristles < kMinBristles || o.bristles > kMaxBristles) {
    return RangeError("bristles", kMinBristles, kMaxBristles, o.bristles);
  }
  if (!std::isfinite(o.stamps_per_radius) || !(o.stamps_per_radius > 0.0)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "render.stamps_per_radius: must be finite and > 0, got ", o.stamps_per_radius));
  }
  if (!std::isfinite(o.ink_per_stamp) || !(o.ink_per_stamp >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("render.ink_per_stamp: must be finite and >= 0, got ", o.ink_per_stamp));
  }
  if (!(o.margin >= 0.0 && o.margin <= kMaxMargin)) {
    return absl::InvalidArgumentError(
        absl::StrCat("render.margin: must be in [0, ", kMaxMargin, "], got ", o.margin));
  }
  if (!std::isfinite(o.scale) || !(o.scale >= 0.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("render.scale: must be finite and >= 0 (0 = auto-fit), got ", o.scale));
  }
  if (!std::isfinite(o.origin_x)) {
    return absl::InvalidArgumentError(
        absl::StrCat("render.origin_x: must be finite, got ", o.origin_x));
  }
  if (!std::isfinite(o.origin_y)) {
    return absl::InvalidArgumentError(
        absl::StrCat("render.origin_y: must be finite, got ", o.origin_y));
  }
  return absl::OkStatus();
}

Image RenderStrokes(const std::vector<std::vector<Footprint>>& strokes,
                    const RenderOptions& options) {
  const int w = options.width;
  const int h = options.height;
  const size_t n = static_cast<size_t>(w) * h;

  Bounds bounds;
  for (const auto& stroke : strokes) {
    for (const Footprint& f : stroke) {
      if (!UsableFootprint(f)) continue;
      const double r = f.radius;
      bounds.Add(f.centre.x - r, f.centre.y - r);
      bounds.Add(f.centre.x + r, f.centre.y + r);
      bounds.Add(f.centre.x - kTipFactor * r * std::cos(f.heading),
                 f.centre.y - kTipFactor * r * std::sin(f.heading));
    }
  }
  const Transform tf = MakeTransform(bounds, options);
  const DropShape shape;

  std::vector<double> density(n, 0.0);
  std::vector<double> stroke(n, 0.0);
  for (size_t s = 0; s < strokes.size(); ++s) {
    if (strokes[s].empty()) continue;
    PixelBox touched;
    PaintStroke(strokes[s], s, tf, options, shape, &stroke, &touched);
    if (touched.Empty()) continue;
    for (int j = touched.y0; j < touched.y1; ++j) {
      for (int i = touched.x0; i < touched.x1; ++i) {
        const size_t p = static_cast<size_t>(j) * w + i;
        density[p] = 1.0 - (1.0 - density[p]) * (1.0 - stroke[p]);
        stroke[p] = 0.0;
      }
    }
  }

  Image image;
  image.width = w;
  image.height = h;
  image.rgb.resize(3 * n);
  const double paper[3] = {static_cast<double>(options.paper.r),
                           static_cast<double>(options.paper.g),
                           static_cast<double>(options.paper.b)};
  const double ink[3] = {static_cast<double>(options.ink.r), static_cast<double>(options.ink.g),
                         static_cast<double>(options.ink.b)};
  for (size_t p = 0; p < n; ++p) {
    const double d = std::clamp(density[p], 0.0, 1.0);
    for (int c = 0; c < 3; ++c) {
      image.rgb[3 * p + c] = Quantize(paper[c] + (ink[c] - paper[c]) * d);  // d = 0: paper
    }
  }
  return image;
}

Image RenderTrajectory(const std::vector<std::vector<Point>>& outlines,
                       const std::vector<Footprint>& footprints, const RenderOptions& options) {
  return RenderTrajectories(outlines, {footprints}, options);
}

Image RenderTrajectories(const std::vector<std::vector<Point>>& outlines,
                         const std::vector<std::vector<Footprint>>& strokes,
                         const RenderOptions& options) {
  const int w = options.width;
  const int h = options.height;
  const size_t n = static_cast<size_t>(w) * h;

  Bounds bounds;
  for (const auto& outline : outlines) {
    for (const Point& p : outline) bounds.Add(p.x, p.y);
  }
  std::vector<std::vector<Footprint>> usable(strokes.size());
  for (size_t i = 0; i < strokes.size(); ++i) {
    for (const Footprint& f : strokes[i]) {
      if (!UsableFootprint(f)) continue;
      usable[i].push_back(f);
      bounds.Add(f.centre.x - f.radius, f.centre.y - f.radius);
      bounds.Add(f.centre.x + f.radius, f.centre.y + f.radius);
    }
  }
  const Transform tf = MakeTransform(bounds, options);

  std::vector<double> canvas(3 * n);
  for (size_t p = 0; p < n; ++p) {
    canvas[3 * p] = options.paper.r;
    canvas[3 * p + 1] = options.paper.g;
    canvas[3 * p + 2] = options.paper.b;
  }

  {  // Outlines: closed grey polygons.
    Layer layer(w, h);
    for (const auto& outline : outlines) {
      const size_t m = outline.size();
      for (size_t k = 0; k < m; ++k) {
        const Point& a = outline[k];
        const Point& b = outline[(k + 1) % m];
        if (!Finite(a) || !Finite(b)) continue;
        layer.Segment(tf.PixelX(a.x), tf.PixelY(a.y), tf.PixelX(b.x), tf.PixelY(b.y),
                      kOutlineHalfWidth);
      }
    }
    layer.CompositeOnto(kOutlineColour, &canvas);
  }
  {  // Footprints: thin circles in the ink colour.
    Layer layer(w, h);
    for (const auto& fps : usable) {
      for (const Footprint& f : fps) {
        layer.Ring(tf.PixelX(f.centre.x), tf.PixelY(f.centre.y), f.radius * tf.scale,
                   kCircleHalfWidth);
      }
    }
    layer.CompositeOnto(options.ink, &canvas);
  }
  {  // Centres: a red polyline with dots.
    Layer layer(w, h);
    for (const auto& fps : usable) {  // one polyline per stroke
      for (size_t k = 0; k + 1 < fps.size(); ++k) {
        layer.Segment(tf.PixelX(fps[k].centre.x), tf.PixelY(fps[k].centre.y),
                      tf.PixelX(fps[k + 1].centre.x), tf.PixelY(fps[k + 1].centre.y),
                      kCentreLineHalfWidth);
      }
      for (const Footprint& f : fps) {
        layer.Dot(tf.PixelX(f.centre.x), tf.PixelY(f.centre.y), kCentreDotRadius);
      }
    }
    layer.CompositeOnto(kCentreColour, &canvas);
  }

  Image image;
  image.width = w;
  image.height = h;
  image.rgb.resize(3 * n);
  for (size_t p = 0; p < 3 * n; ++p) image.rgb[p] = Quantize(canvas[p]);
  return image;
}

uint64_t ImageHash(const Image& image) {
  uint64_t hash = 14695981039346656037ull;
  auto mix = [&hash](uint8_t byte) {
    hash ^= byte;
    hash *= 1099511628211ull;
  };
  const uint32_t dims[2] = {static_cast<uint32_t>(image.width),
                            static_cast<uint32_t>(image.height)};
  for (uint32_t d : dims) {
    for (int k = 0; k < 4; ++k) mix(static_cast<uint8_t>(d >> (8 * k)));
  }
  for (uint8_t byte : image.rgb) mix(byte);
  return hash;
}

absl::Status WritePng(const Image& image, const std::string& path) {
  if (image.width <= 0 || image.height <= 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("WritePng: empty image (", image.width, "x", image.height, ") for ", path));
  }
  const size_t expected = static_cast<size_t>(image.width) * image.height * 3;
  if (image.rgb.size() != expected) {
    return absl::InvalidArgumentError(absl::StrCat("WritePng: image of ", image.width, "x",
                                                   image.height, " needs ", expected,
                                                   " rgb bytes, has ", image.rgb.size()));
  }
  FILE* file = std::fopen(path.c_str(), "wb");
  if (file == nullptr) {
    const int err = errno;
    return absl::DataLossError(
        absl::StrCat("WritePng: cannot open ", path, " for writing: ", std::strerror(err)));
  }
  PngErrorState error;
  const bool ok = WritePngStream(file, image, &error);
  const bool closed = std::fclose(file) == 0;
  if (!ok || !closed) {
    std::remove(path.c_str());  // do not leave a truncated PNG behind
    return absl::DataLossError(
        absl::StrCat("WritePng: cannot write ", path, ": ", ok ? "close failed" : error.message));
  }
  return absl::OkStatus();
}

}  // namespace rpgpe::brush
