// Specification of the stroke renderer (experiments/brush_render/render.h): option
// validation, determinism and a golden image hash, where ink lands, the drop
// shape of a footprint, ink running out along a stroke, the trajectory
// picture, the canvas transform and PNG output.
#include <png.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "experiments/brush_render/render.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace rpgpe::brush {
namespace {

using ::testing::HasSubstr;

// 12 footprints along a gentle arc (a quarter of a circle of radius 30),
// radius growing from 2 to 3, heading along the tangent.
std::vector<Footprint> ArcFootprints() {
  std::vector<Footprint> fps;
  for (int k = 0; k < 12; ++k) {
    const double t = k / 11.0;
    const double angle = 0.5 * std::numbers::pi * t;
    Footprint f;
    f.centre = {30.0 * std::sin(angle), 30.0 - 30.0 * std::cos(angle)};
    f.radius = 2.0 + t;
    f.heading = angle;
    fps.push_back(f);
  }
  return fps;
}

// The pixel holding world point (x, y) under an explicit scale/origin
// transform: pixel x = (x - origin_x) * scale, pixel y = height - (y -
// origin_y) * scale.
struct Pixel {
  int i;
  int j;
};
Pixel PixelOf(const RenderOptions& o, double x, double y) {
  return {static_cast<int>(std::floor((x - o.origin_x) * o.scale)),
          static_cast<int>(std::floor(o.height - (y - o.origin_y) * o.scale))};
}

Rgb At(const Image& image, int i, int j) {
  const size_t p = (static_cast<size_t>(j) * image.width + i) * 3;
  return {image.rgb[p], image.rgb[p + 1], image.rgb[p + 2]};
}

bool SameColour(Rgb a, Rgb b) { return a.r == b.r && a.g == b.g && a.b == b.b; }

// Ink density recovered from the red channel: 0 on paper, 1 on pure ink.
double Density(const Image& image, const RenderOptions& o, int i, int j) {
  return (static_cast<double>(o.paper.r) - At(image, i, j).r) /
         (static_cast<double>(o.paper.r) - o.ink.r);
}

// Mean density over the pixels whose centres lie in the world rectangle.
double MeanDensity(const Image& image, const RenderOptions& o, double x0, double x1, double y0,
                   double y1) {
  double sum = 0.0;
  int count = 0;
  for (int j = 0; j < image.height; ++j) {
    for (int i = 0; i < image.width; ++i) {
      const double x = o.origin_x + (i + 0.5) / o.scale;
      const double y = o.origin_y + (o.height - (j + 0.5)) / o.scale;
      if (x < x0 || x > x1 || y < y0 || y > y1) continue;
      sum += Density(image, o, i, j);
      ++count;
    }
  }
  return count > 0 ? sum / count : 0.0;
}

// ---------------------------------------------------------------------------
// Validation.

TEST(ValidateRenderOptions, AcceptsDefaults) {
  EXPECT_TRUE(ValidateRenderOptions(RenderOptions{}).ok());
}

TEST(ValidateRenderOptions, NamesFieldAndRange) {
  RenderOptions o;
  o.width = 3;
  const absl::Status status = ValidateRenderOptions(o);
  EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(status.message(), "render.width: must be in [16, 8192], got 3");
}

TEST(ValidateRenderOptions, NamesTheFieldForEachBadOption) {
  const double nan = std::nan("");
  const double inf = std::numeric_limits<double>::infinity();
  struct Case {
    std::string field;
    std::function<void(RenderOptions&)> spoil;
  };
  const std::vector<Case> cases = {
      {"render.width", [](RenderOptions& o) { o.width = 15; }},
      {"render.width", [](RenderOptions& o) { o.width = 8193; }},
      {"render.height", [](RenderOptions& o) { o.height = 0; }},
      {"render.height", [](RenderOptions& o) { o.height = 10000; }},
      {"render.bristles", [](RenderOptions& o) { o.bristles = 0; }},
      {"render.bristles", [](RenderOptions& o) { o.bristles = 1001; }},
      {"render.stamps_per_radius", [](RenderOptions& o) { o.stamps_per_radius = 0.0; }},
      {"render.stamps_per_radius", [](RenderOptions& o) { o.stamps_per_radius = -1.0; }},
      {"render.stamps_per_radius", [nan](RenderOptions& o) { o.stamps_per_radius = nan; }},
      {"render.stamps_per_radius", [inf](RenderOptions& o) { o.stamps_per_radius = inf; }},
      {"render.ink_per_stamp", [](RenderOptions& o) { o.ink_per_stamp = -0.001; }},
      {"render.ink_per_stamp", [nan](RenderOptions& o) { o.ink_per_stamp = nan; }},
      {"render.ink_per_stamp", [inf](RenderOptions& o) { o.ink_per_stamp = inf; }},
      {"render.margin", [](RenderOptions& o) { o.margin = -0.01; }},
      {"render.margin", [](RenderOptions& o) { o.margin = 0.46; }},
      {"render.margin", [nan](RenderOptions& o) { o.margin = nan; }},
      {"render.scale", [](RenderOptions& o) { o.scale = -1.0; }},
      {"render.scale", [nan](RenderOptions& o) { o.scale = nan; }},
      {"render.scale", [inf](RenderOptions& o) { o.scale = inf; }},
      {"render.origin_x", [nan](RenderOptions& o) { o.origin_x = nan; }},
      {"render.origin_x", [inf](RenderOptions& o) { o.origin_x = -inf; }},
      {"render.origin_y", [nan](RenderOptions& o) { o.origin_y = nan; }},
      {"render.origin_y", [inf](RenderOptions& o) { o.origin_y = inf; }},
  };
  for (const Case& c : cases) {
    RenderOptions o;
    c.spoil(o);
    const absl::Status status = ValidateRenderOptions(o);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << c.field;
    EXPECT_THAT(status.message(), HasSubstr(c.field + ":")) << status;
  }
}

TEST(ValidateRenderOptions, AcceptsBoundaryValues) {
  RenderOptions o;
  o.width = 16;
  o.height = 8192;
  o.bristles = 1000;
  o.ink_per_stamp = 0.0;
  o.margin = 0.45;
  o.scale = 0.0;
  EXPECT_TRUE(ValidateRenderOptions(o).ok());
  o.width = 8192;
  o.height = 16;
  o.bristles = 1;
  o.margin = 0.0;
  o.scale = 12.5;
  o.origin_x = -1e6;
  o.origin_y = 1e6;
  EXPECT_TRUE(ValidateRenderOptions(o).ok());
}

// ---------------------------------------------------------------------------
// Determinism.

TEST(RenderStrokes, SameInputsGiveIdenticalImages) {
  const RenderOptions o;
  const Image a = RenderStrokes({ArcFootprints()}, o);
  const Image b = RenderStrokes({ArcFootprints()}, o);
  ASSERT_EQ(a.width, o.width);
  ASSERT_EQ(a.height, o.height);
  ASSERT_EQ(a.rgb.size(), static_cast<size_t>(o.width) * o.height * 3);
  EXPECT_EQ(a.rgb, b.rgb);
  EXPECT_EQ(ImageHash(a), ImageHash(b));
}

TEST(RenderStrokes, TextureSeedChangesTheImage) {
  RenderOptions o;
  const uint64_t h1 = ImageHash(RenderStrokes({ArcFootprints()}, o));
  o.texture_seed = 2;
  EXPECT_NE(ImageHash(RenderStrokes({ArcFootprints()}, o)), h1);
}

TEST(RenderStrokes, StrokeIndexSeedsTheTexture) {
  // The same footprints as stroke 1 (after an empty, skipped stroke 0) get a
  // different texture than as stroke 0.
  const RenderOptions o;
  const uint64_t first = ImageHash(RenderStrokes({ArcFootprints()}, o));
  EXPECT_NE(ImageHash(RenderStrokes({{}, ArcFootprints()}, o)), first);
}

TEST(RenderStrokes, GoldenHash) {
  // golden: changes only if the renderer changes; update deliberately.
  constexpr uint64_t kGolden = 0xceb757344dd11797ull;
  EXPECT_EQ(ImageHash(RenderStrokes({ArcFootprints()}, RenderOptions{})), kGolden)
      << std::hex << "0x" << ImageHash(RenderStrokes({ArcFootprints()}, RenderOptions{}));
}

// ---------------------------------------------------------------------------
// Where ink lands.

TEST(RenderStrokes, NoStrokesIsPlainPaper) {
  const RenderOptions o;
  for (const Image& image : {RenderStrokes({}, o), RenderStrokes({{}, {}}, o)}) {
    ASSERT_EQ(image.rgb.size(), static_cast<size_t>(o.width) * o.height * 3);
    for (int j = 0; j < image.height; ++j) {
      for (int i = 0; i < image.width; ++i) {
        ASSERT_TRUE(SameColour(At(image, i, j), o.paper)) << i << "," << j;
      }
    }
  }
}

TEST(RenderStrokes, InkAtFootprintCentresAndPaperFarAway) {
  RenderOptions o;
  o.scale = 8.0;  // the arc spans x in [0, 30], y in [0, 30]
  o.origin_x = -10.0;
  o.origin_y = -10.0;
  const Image image = RenderStrokes({ArcFootprints()}, o);
  for (const Footprint& f : ArcFootprints()) {
    const Pixel p = PixelOf(o, f.centre.x, f.centre.y);
    const Rgb c = At(image, p.i, p.j);
    EXPECT_LT(c.r, o.paper.r) << f.centre.x << "," << f.centre.y;
    EXPECT_LT(c.g, o.paper.g);
    EXPECT_LT(c.b, o.paper.b);
  }
  // World (-8, 40) and (40, -8) are > 10 radii from every footprint.
  for (const Pixel p : {PixelOf(o, -8.0, 40.0), PixelOf(o, 40.0, -8.0), Pixel{0, 0},
                        Pixel{o.width - 1, o.height - 1}}) {
    EXPECT_TRUE(SameColour(At(image, p.i, p.j), o.paper)) << p.i << "," << p.j;
  }
}

TEST(RenderStrokes, UsesTheInkColour) {
  RenderOptions o;
  o.ink = {200, 20, 20};
  o.paper = {255, 255, 255};
  o.bristles = 400;
  o.ink_per_stamp = 0.0;
  o.scale = 20.0;
  o.origin_x = -5.0;
  o.origin_y = -5.0;
  const Image image = RenderStrokes({{Footprint{{0.0, 0.0}, 1.0, 0.0}}}, o);
  const Pixel p = PixelOf(o, 0.0, 0.0);
  const Rgb c = At(image, p.i, p.j);
  EXPECT_LT(c.r, 255);
  EXPECT_LT(c.g, 100);  // mostly ink: (200, 20, 20) over white
  EXPECT_GT(c.r, c.g + 100);
  EXPECT_EQ(c.g, c.b);
}

// ---------------------------------------------------------------------------
// The drop shape.

class DropShapeTest : public ::testing::Test {
 protected:
  void SetUp() override {
    o_.width = 200;
    o_.height = 200;
    o_.bristles = 400;
    o_.ink_per_stamp = 0.0;
    o_.scale = 20.0;  // radius 1 is 20 px; world (0, 0) is pixel (100, 100)
    o_.origin_x = -5.0;
    o_.origin_y = -5.0;
    image_ = RenderStrokes({{Footprint{{0.0, 0.0}, 1.0, 0.0}}}, o_);
  }
  double DensityAt(double x, double y) const {
    const Pixel p = PixelOf(o_, x, y);
    return Density(image_, o_, p.i, p.j);
  }
  RenderOptions o_;
  Image image_;
};

TEST_F(DropShapeTest, TipTrailsBehindTheDisc) {
  EXPECT_GT(DensityAt(0.0, 0.0), 0.8);   // centre: solid
  EXPECT_GT(DensityAt(-1.4, 0.0), 0.8);  // tip region, 1.4 r behind
  EXPECT_EQ(DensityAt(1.4, 0.0), 0.0);   // 1.4 r in front: outside the disc
}

TEST_F(DropShapeTest, IsTheConvexHullNotABox) {
  // At 1.4 r behind the hull is only ~0.27 r wide; 0.6 r to either side is
  // outside it (and outside the disc).
  EXPECT_EQ(DensityAt(-1.4, 0.6), 0.0);
  EXPECT_EQ(DensityAt(-1.4, -0.6), 0.0);
  // Beyond the tip point Q = centre - 1.8 r.
  EXPECT_EQ(DensityAt(-2.0, 0.0), 0.0);
  // The disc's sides are inked, beyond them is paper.
  EXPECT_GT(DensityAt(0.0, 0.9), 0.5);
  EXPECT_GT(DensityAt(0.0, -0.9), 0.5);
  EXPECT_EQ(DensityAt(0.0, 1.2), 0.0);
  EXPECT_EQ(DensityAt(0.0, -1.2), 0.0);
}

TEST_F(DropShapeTest, FollowsTheHeading) {
  // Heading +y: the tip trails below the centre.
  const Image up = RenderStrokes({{Footprint{{0.0, 0.0}, 1.0, std::numbers::pi / 2}}}, o_);
  const Pixel behind = PixelOf(o_, 0.0, -1.4);
  const Pixel ahead = PixelOf(o_, 0.0, 1.4);
  EXPECT_GT(Density(up, o_, behind.i, behind.j), 0.8);
  EXPECT_EQ(Density(up, o_, ahead.i, ahead.j), 0.0);
}

TEST_F(DropShapeTest, HeadingInterpolatesAlongTheShortestAngle) {
  // Headings just either side of pi: the stamps in between head ~pi (tip at
  // +x), never through 0 (which would put a tip at -x).
  const double eps = 0.05;
  const Image image = RenderStrokes({{Footprint{{0.0, 0.0}, 1.0, std::numbers::pi - eps},
                                      Footprint{{0.5, 0.0}, 1.0, -std::numbers::pi + eps}}},
                                    o_);
  const Pixel tip = PixelOf(o_, 1.4 + 0.5, 0.0);
  const Pixel front = PixelOf(o_, -1.4, 0.0);
  EXPECT_GT(Density(image, o_, tip.i, tip.j), 0.8);
  EXPECT_EQ(Density(image, o_, front.i, front.j), 0.0);
}

// ---------------------------------------------------------------------------
// Ink runs out.

std::vector<Footprint> StraightStroke() {
  std::vector<Footprint> fps;
  for (int k = 0; k <= 100; ++k) fps.push_back(Footprint{{1.0 * k, 0.0}, 1.0, 0.0});
  return fps;
}

RenderOptions StraightStrokeOptions() {
  RenderOptions o;
  o.width = 640;
  o.height = 64;
  o.scale = 6.0;
  o.origin_x = -3.0;
  o.origin_y = -64.0 / 6.0 / 2.0;
  return o;
}

TEST(RenderStrokes, InkRunsOutAlongALongStroke) {
  RenderOptions o = StraightStrokeOptions();
  o.ink_per_stamp = 0.002;  // 400 stamps use up 0.8 of every load
  const Image image = RenderStrokes({StraightStroke()}, o);
  const double first = MeanDensity(image, o, 0.0, 20.0, -1.0, 1.0);
  const double last = MeanDensity(image, o, 80.0, 100.0, -1.0, 1.0);
  EXPECT_GT(first, 0.3);
  EXPECT_LT(last, 0.5 * first);
}

TEST(RenderStrokes, WithoutDepletionTheStrokeIsEven) {
  RenderOptions o = StraightStrokeOptions();
  o.ink_per_stamp = 0.0;
  const Image image = RenderStrokes({StraightStroke()}, o);
  const double first = MeanDensity(image, o, 0.0, 20.0, -1.0, 1.0);
  const double last = MeanDensity(image, o, 80.0, 100.0, -1.0, 1.0);
  EXPECT_GT(first, 0.3);
  EXPECT_NEAR(last, first, 0.02);
}

// ---------------------------------------------------------------------------
// Canvas transform.

TEST(RenderStrokes, AutoFitCentresTheFootprintWithTheMargin) {
  RenderOptions o;  // 640 x 480, margin 0.06
  o.bristles = 400;
  o.ink_per_stamp = 0.0;
  // Heading +y: the footprint spans x in [9, 11], y in [18.2, 21] (tip below),
  // so height limits: 2.8 units -> 480 * 0.88 px.
  const Image image = RenderStrokes({{Footprint{{10.0, 20.0}, 1.0, std::numbers::pi / 2}}}, o);
  int min_i = o.width, max_i = -1, min_j = o.height, max_j = -1;
  for (int j = 0; j < image.height; ++j) {
    for (int i = 0; i < image.width; ++i) {
      if (SameColour(At(image, i, j), o.paper)) continue;
      min_i = std::min(min_i, i);
      max_i = std::max(max_i, i);
      min_j = std::min(min_j, j);
      max_j = std::max(max_j, j);
    }
  }
  const double scale = 480 * 0.88 / 2.8;
  // Disc: x extent 2 units, centred horizontally.
  EXPECT_NEAR(min_i, 320 - scale, 2.0);
  EXPECT_NEAR(max_i, 320 + scale, 2.0);
  // Top of the disc at the top margin; the bristle tips stop short of Q by at
  // most 12% of the shape, so the bottom is within that of the margin.
  EXPECT_NEAR(min_j, 480 * 0.06, 2.0);
  EXPECT_LE(max_j, 480 * 0.94 + 1.0);
  EXPECT_GE(max_j, 480 * 0.94 - 0.12 * 1.8 * scale);
}

// ---------------------------------------------------------------------------
// Trajectory picture.

TEST(RenderTrajectory, DrawsOutlinesFootprintsAndCentres) {
  RenderOptions o;
  o.width = 200;
  o.height = 200;
  o.scale = 20.0;  // world (0, 0) is pixel (100, 100)
  o.origin_x = -5.0;
  o.origin_y = -5.0;
  const std::vector<std::vector<Point>> outlines = {{{-3, -3}, {3, -3}, {3, 3}, {-3, 3}}};
  const std::vector<Footprint> fps = {{{-1.0, 0.0}, 0.5, 0.0}, {{1.0, 0.0}, 0.5, 0.0}};
  const Image image = RenderTrajectory(outlines, fps, o);
  ASSERT_EQ(image.width, 200);
  ASSERT_EQ(image.height, 200);
  // The outline: bottom edge midpoint, right edge midpoint, and the closing
  // edge (last point back to the first), all darker than paper and greyer
  // (the paper is warm: r > b; the outline pulls r and b together).
  for (const Point p : {Point{0.0, -3.0}, Point{3.0, 0.0}, Point{-3.0, 0.0}}) {
    const Pixel px = PixelOf(o, p.x, p.y);
    const Rgb c = At(image, px.i, px.j);
    EXPECT_LT(c.g, o.paper.g - 40) << p.x << "," << p.y;
    EXPECT_LT(c.r - c.b, o.paper.r - o.paper.b) << p.x << "," << p.y;
  }
  // A footprint's circle (the top point of the first one), darker than paper.
  const Pixel top = PixelOf(o, -1.0, 0.5);
  EXPECT_LT(At(image, top.i, top.j).r, o.paper.r);
  // The centre line between the footprints is red.
  const Pixel mid = PixelOf(o, 0.0, 0.0);
  const Rgb m = At(image, mid.i, mid.j);
  EXPECT_GT(m.r, m.g + 80);
  // Inside a circle, off the centre line: paper. Far away: paper.
  const Pixel inside = PixelOf(o, -1.0, 0.25);
  EXPECT_TRUE(SameColour(At(image, inside.i, inside.j), o.paper));
  EXPECT_TRUE(SameColour(At(image, 2, 2), o.paper));
  const Pixel between = PixelOf(o, 0.0, 1.5);
  EXPECT_TRUE(SameColour(At(image, between.i, between.j), o.paper));
}

TEST(RenderTrajectory, AutoFitKeepsEverythingOnTheCanvasAndIsDeterministic) {
  const RenderOptions o;
  const std::vector<std::vector<Point>> outlines = {{{0, 0}, {100, 0}, {100, 50}, {0, 50}}};
  std::vector<Footprint> fps = ArcFootprints();  // inside the outline after the shift
  for (Footprint& f : fps) f.centre = {f.centre.x + 10.0, f.centre.y + 10.0};
  const Image a = RenderTrajectory(outlines, fps, o);
  const Image b = RenderTrajectory(outlines, fps, o);
  EXPECT_EQ(ImageHash(a), ImageHash(b));
  // The outline is the bounding box: its bottom-left corner sits at the
  // margin (x: 100 units limit the width, 640 * 0.88 px; centred vertically).
  const double scale = 640 * 0.88 / 100.0;
  const int i = static_cast<int>(640 * 0.06);
  const int j = static_cast<int>(240 + 25.0 * scale);
  EXPECT_FALSE(SameColour(At(a, i, j), o.paper));
  EXPECT_TRUE(SameColour(At(a, 5, 5), o.paper));
}

// ---------------------------------------------------------------------------
// ImageHash.

TEST(ImageHash, IsFnv1aOverSizeAndPixels) {
  // FNV-1a 64 of the 8 bytes 00 00 00 00 00 00 00 00.
  EXPECT_EQ(ImageHash(Image{}), 0xa8c7f832281a39c5ull);
  // ... of 01 00 00 00 01 00 00 00 ff 00 80.
  EXPECT_EQ(ImageHash(Image{1, 1, {0xff, 0x00, 0x80}}), 0x67c3fd710f4ab06eull);
  Image a{2, 3, std::vector<uint8_t>(18, 7)};
  Image b{3, 2, std::vector<uint8_t>(18, 7)};
  EXPECT_NE(ImageHash(a), ImageHash(b));
  const uint64_t before = ImageHash(a);
  a.rgb[17] = 8;
  EXPECT_NE(ImageHash(a), before);
}

// ---------------------------------------------------------------------------
// WritePng.

TEST(WritePng, RoundTripsThroughLibpng) {
  RenderOptions o;
  o.width = 97;  // odd sizes catch stride mistakes
  o.height = 61;
  const Image image = RenderStrokes({ArcFootprints()}, o);
  const std::string path = ::testing::TempDir() + "/brush_render_test_roundtrip.png";
  ASSERT_TRUE(WritePng(image, path).ok());

  png_image read;
  std::memset(&read, 0, sizeof(read));
  read.version = PNG_IMAGE_VERSION;
  ASSERT_NE(png_image_begin_read_from_file(&read, path.c_str()), 0) << read.message;
  EXPECT_EQ(read.width, 97u);
  EXPECT_EQ(read.height, 61u);
  read.format = PNG_FORMAT_RGB;
  std::vector<uint8_t> pixels(PNG_IMAGE_SIZE(read));
  ASSERT_NE(png_image_finish_read(&read, nullptr, pixels.data(), 0, nullptr), 0) << read.message;
  EXPECT_EQ(pixels, image.rgb);
  std::remove(path.c_str());
}

TEST(WritePng, UnwritablePathIsDataLossNamingThePath) {
  const Image image = RenderStrokes({}, RenderOptions{});
  const std::string path = "/nonexistent-dir/x.png";
  const absl::Status status = WritePng(image, path);
  EXPECT_EQ(status.code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(status.message(), HasSubstr(path));
}

TEST(WritePng, EmptyImageIsInvalidArgument) {
  const std::string path = ::testing::TempDir() + "/brush_render_test_empty.png";
  EXPECT_EQ(WritePng(Image{}, path).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(WritePng(Image{4, 0, {}}, path).code(), absl::StatusCode::kInvalidArgument);
  // Pixels that do not match the size are rejected too.
  EXPECT_EQ(WritePng(Image{4, 4, std::vector<uint8_t>(10)}, path).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(std::fopen(path.c_str(), "rb"), nullptr);  // nothing written
}

}  // namespace
}  // namespace rpgpe::brush
