// TensorBoard event files (client/output/tensorboard.h) against fixed facts, since
// TensorBoard itself is not installable here: the CRC-32C check value, the
// TFRecord mask formula, and a golden event file (tests/data/golden.tfevents)
// written byte by byte from the published format description.
#include "client/output/tensorboard.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

namespace rpgpe {
namespace {

using ::testing::HasSubstr;
using ::testing::StartsWith;

std::string Bytes(std::initializer_list<int> bytes) {
  std::string out;
  for (int b : bytes) out.push_back(static_cast<char>(b));
  return out;
}

std::string ReadBinary(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::string SourceDir() {
  const char* dir = std::getenv("RPGPE_SOURCE_DIR");
  return dir != nullptr ? dir : ".";
}

TEST(Crc32c, CheckValueAndKnownVectors) {
  // The CRC catalogue's check value of CRC-32C (iSCSI, RFC 3720).
  EXPECT_EQ(Crc32c("123456789"), 0xE3069283u);
  EXPECT_EQ(Crc32c(""), 0u);
  // RFC 3720 B.4: 32 bytes of zeros, and of 0xff.
  EXPECT_EQ(Crc32c(std::string(32, '\0')), 0x8A9136AAu);
  EXPECT_EQ(Crc32c(std::string(32, '\xff')), 0x62A8AB43u);
}

TEST(Crc32c, TfRecordMask) {
  // ((crc >> 15) | (crc << 17)) + 0xa282ead8, mod 2^32, worked by hand:
  //   0: 0 + 0xa282ead8.
  EXPECT_EQ(MaskCrc32c(0), 0xa282ead8u);
  //   1: 1 >> 15 = 0, 1 << 17 = 0x20000; + 0xa282ead8 = 0xa284ead8.
  EXPECT_EQ(MaskCrc32c(1), 0xa284ead8u);
  //   0x8000: 0x8000 >> 15 = 1, 0x8000 << 17 = 0x1'0000'0000 = 0 mod 2^32; 1 + 0xa282ead8.
  EXPECT_EQ(MaskCrc32c(0x8000), 0xa282ead9u);
  //   0xffffffff: the rotation is 0xffffffff; + 0xa282ead8 wraps to 0xa282ead7.
  EXPECT_EQ(MaskCrc32c(0xffffffffu), 0xa282ead7u);
  //   0xE3069283 (the check value): >> 15 = 0x1c60d, << 17 = 0x25060000 (mod 2^32),
  //   or = 0x2507c60d; + 0xa282ead8 = 0xc78ab0e5.
  EXPECT_EQ(MaskCrc32c(0xE3069283u), 0xc78ab0e5u);
}

// The golden file, derived by hand from the format description in
// client/output/tensorboard.h (proto3 wire format: a key byte is field << 3 |
// wire type; 1 = fixed64, 0 = varint, 2 = length-delimited, 5 = fixed32;
// integers little endian). CRCs were computed with a bit-by-bit CRC-32C
// (reflected polynomial 0x82f63b78, initial and final xor 0xffffffff) that
// is independent of the table in tensorboard.cc, and checked against the
// check value above; the two Event payloads were also parsed and
// re-serialized, bit for bit, by python3-protobuf with a descriptor of
// event.proto's fields 1, 2, 3 and 5.
const std::string& GoldenBytes() {
  static const std::string* const kGolden = new std::string(
      // Record 1: Event{wall_time: 1.5, file_version: "brain.Event:2"}, 24 bytes.
      Bytes({0x18, 0, 0, 0, 0, 0, 0, 0}) +     // uint64 length 24
      Bytes({0xa3, 0x7f, 0x4b, 0x22}) +        // masked crc32c(length) = mask(0x4a65bfe4)
      Bytes({0x09}) +                          // field 1 (wall_time), fixed64
      Bytes({0, 0, 0, 0, 0, 0, 0xf8, 0x3f}) +  // 1.5 = 0x3ff8000000000000
      Bytes({0x1a, 0x0d}) +                    // field 3 (file_version), 13 bytes
      "brain.Event:2" +                        //
      Bytes({0x2a, 0x28, 0x64, 0x6c}) +        // masked crc32c(data) = mask(0x9ea964f0)
      // Record 2: Event{wall_time: 2, step: 300, summary: {value: {tag:
      // "mean_return", simple_value: -2.5}}}, 34 bytes.
      Bytes({0x22, 0, 0, 0, 0, 0, 0, 0}) +  // uint64 length 34
      Bytes({0x78, 0x11, 0x3d, 0xfd}) +     // masked crc32c(length) = mask(0x13502d5d)
      Bytes({0x09}) +                       // field 1 (wall_time), fixed64
      Bytes({0, 0, 0, 0, 0, 0, 0, 0x40}) +  // 2.0 = 0x4000000000000000
      Bytes({0x10, 0xac, 0x02}) +           // field 2 (step), varint 300 = 0b10'0101100
      Bytes({0x2a, 0x14}) +                 // field 5 (summary), 20 bytes
      Bytes({0x0a, 0x12}) +                 //   Summary field 1 (value), 18 bytes
      Bytes({0x0a, 0x0b}) +                 //     Value field 1 (tag), 11 bytes
      "mean_return" +                       //
      Bytes({0x15}) +                       //     Value field 2 (simple_value), fixed32
      Bytes({0, 0, 0x20, 0xc0}) +           //     -2.5f = 0xc0200000
      Bytes({0xdc, 0x12, 0x32, 0x88}));     // masked crc32c(data) = mask(0x940272d7)
  return *kGolden;
}

TEST(TensorBoard, TheGoldenFileIsTheHandDerivedBytes) {
  const std::string file = ReadBinary(SourceDir() + "/tests/data/golden.tfevents");
  ASSERT_EQ(file.size(), 90u);
  EXPECT_EQ(file, GoldenBytes());
}

TEST(TensorBoard, EventsAndFramesMatchTheGoldenFile) {
  // The unmasked CRCs of the derivation above.
  EXPECT_EQ(Crc32c(Bytes({0x18, 0, 0, 0, 0, 0, 0, 0})), 0x4a65bfe4u);
  EXPECT_EQ(Crc32c(Bytes({0x22, 0, 0, 0, 0, 0, 0, 0})), 0x13502d5du);
  const std::string first = FileVersionEvent(1.5);
  const std::string second = ScalarsEvent(2.0, 300, {{"mean_return", -2.5f}});
  EXPECT_EQ(first.size(), 24u);
  EXPECT_EQ(second.size(), 34u);
  EXPECT_EQ(Crc32c(first), 0x9ea964f0u);
  EXPECT_EQ(Crc32c(second), 0x940272d7u);
  EXPECT_EQ(TfRecordFrame(first) + TfRecordFrame(second), GoldenBytes());
}

TEST(TensorBoard, ZeroStepAndNegativeStepEncoding) {
  // proto3 leaves a zero step out; a negative int64 is a 10-byte varint.
  EXPECT_EQ(ScalarsEvent(0, 0, {}), Bytes({0x2a, 0x00}));
  EXPECT_EQ(ScalarsEvent(0, -1, {}),
            Bytes({0x10, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01, 0x2a, 0x00}));
}

TEST(TensorBoard, WriterNamesTheFileAsTensorBoardExpectsAndFramesEveryRecord) {
  const std::string dir =
      (std::filesystem::temp_directory_path() / "rpgpe_tensorboard_test" / "nested").string();
  std::filesystem::remove_all(dir);
  absl::StatusOr<std::unique_ptr<TensorBoardWriter>> writer =
      TensorBoardWriter::Open(dir, 1765000000.75, "host-a");
  ASSERT_TRUE(writer.ok()) << writer.status();
  EXPECT_EQ((*writer)->path(), dir + "/events.out.tfevents.1765000000.host-a");
  IterationRecord record;
  record.iteration = 4;
  record.mean_return = -12.5;
  record.test_return = -10.25;
  record.lambda = 1e-6;
  ASSERT_TRUE((*writer)->Write(record, 1765000001.5).ok());
  record.iteration = 5;
  record.test_return.reset();
  ASSERT_TRUE((*writer)->Write(record, 1765000002.5).ok());
  ASSERT_TRUE((*writer)->Close().ok());

  const std::string file = ReadBinary((*writer)->path());
  const std::string expected = TfRecordFrame(FileVersionEvent(1765000000.75)) +
                               TfRecordFrame(ScalarsEvent(1765000001.5, 4,
                                                          {{"mean_return", -12.5f},
                                                           {"test_return", -10.25f},
                                                           {"lambda", 1e-6f},
                                                           {"baseline", 0.0f},
                                                           {"v_hat", 0.0f},
                                                           {"grad_j_norm", 0.0f},
                                                           {"direction_norm", 0.0f},
                                                           {"total_steps", 0.0f},
                                                           {"seconds", 0.0f}})) +
                               TfRecordFrame(ScalarsEvent(1765000002.5, 5,
                                                          {{"mean_return", -12.5f},
                                                           {"lambda", 1e-6f},
                                                           {"baseline", 0.0f},
                                                           {"v_hat", 0.0f},
                                                           {"grad_j_norm", 0.0f},
                                                           {"direction_norm", 0.0f},
                                                           {"total_steps", 0.0f},
                                                           {"seconds", 0.0f}}));
  EXPECT_EQ(file, expected);

  // Walk the frames as a TFRecord reader does: length, its CRC, data, its CRC.
  size_t at = 0;
  int frames = 0;
  while (at < file.size()) {
    ASSERT_LE(at + 12, file.size());
    uint64_t length = 0;
    for (int i = 7; i >= 0; --i) length = length << 8 | static_cast<uint8_t>(file[at + i]);
    auto u32 = [&file](size_t p) {
      return static_cast<uint32_t>(static_cast<uint8_t>(file[p])) |
             static_cast<uint32_t>(static_cast<uint8_t>(file[p + 1])) << 8 |
             static_cast<uint32_t>(static_cast<uint8_t>(file[p + 2])) << 16 |
             static_cast<uint32_t>(static_cast<uint8_t>(file[p + 3])) << 24;
    };
    EXPECT_EQ(u32(at + 8), MaskCrc32c(Crc32c(file.substr(at, 8))));
    ASSERT_LE(at + 12 + length + 4, file.size());
    EXPECT_EQ(u32(at + 12 + length), MaskCrc32c(Crc32c(file.substr(at + 12, length))));
    at += 12 + length + 4;
    ++frames;
  }
  EXPECT_EQ(frames, 3);
}

TEST(TensorBoard, AnUnusableDirectoryIsAnErrorNamingTheFlag) {
  absl::StatusOr<std::unique_ptr<TensorBoardWriter>> none = TensorBoardWriter::Open("", 1, "h");
  EXPECT_EQ(none.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(none.status().message()), StartsWith("--tensorboard-dir"));
  absl::StatusOr<std::unique_ptr<TensorBoardWriter>> under_a_file =
      TensorBoardWriter::Open("/dev/null/x", 1, "h");
  EXPECT_EQ(under_a_file.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(under_a_file.status().message()),
              HasSubstr("--tensorboard-dir: cannot create"));
}

}  // namespace
}  // namespace rpgpe
