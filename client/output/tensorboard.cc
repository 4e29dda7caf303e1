#include "client/output/tensorboard.h"

#include <array>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <system_error>

#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

// The table of the reflected CRC-32C: entry i is the CRC of byte i.
std::array<uint32_t, 256> MakeCrc32cTable() {
  std::array<uint32_t, 256> table{};
  for (uint32_t i = 0; i < 256; ++i) {
    uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1) != 0 ? (c >> 1) ^ 0x82f63b78u : c >> 1;
    table[i] = c;
  }
  return table;
}

void PutVarint(uint64_t v, std::string* out) {
  while (v >= 0x80) {
    out->push_back(static_cast<char>((v & 0x7f) | 0x80));
    v >>= 7;
  }
  out->push_back(static_cast<char>(v));
}

// Little-endian fixed-width integer.
template <typename T>
void PutFixed(T v, std::string* out) {
  for (size_t i = 0; i < sizeof(T); ++i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xff));
}

// Field `number` of wire type `type`: the key varint (number << 3 | type).
void PutKey(int number, int type, std::string* out) {
  PutVarint(static_cast<uint64_t>(number) << 3 | static_cast<uint64_t>(type), out);
}

void PutBytes(int number, absl::string_view bytes, std::string* out) {
  PutKey(number, 2, out);
  PutVarint(bytes.size(), out);
  out->append(bytes.data(), bytes.size());
}

void PutDouble(int number, double v, std::string* out) {
  uint64_t bits;
  std::memcpy(&bits, &v, sizeof(bits));
  PutKey(number, 1, out);
  PutFixed(bits, out);
}

void PutFloat(int number, float v, std::string* out) {
  uint32_t bits;
  std::memcpy(&bits, &v, sizeof(bits));
  PutKey(number, 5, out);
  PutFixed(bits, out);
}

// Event.wall_time and Event.step (proto3: 0 is not written).
std::string EventHeader(double wall_time, int64_t step) {
  std::string event;
  if (wall_time != 0.0) PutDouble(1, wall_time, &event);
  if (step != 0) {
    PutKey(2, 0, &event);
    PutVarint(static_cast<uint64_t>(step), &event);  // int64: two's complement varint
  }
  return event;
}

}  // namespace

uint32_t Crc32c(absl::string_view data) {
  static const std::array<uint32_t, 256> kTable = MakeCrc32cTable();
  uint32_t c = 0xffffffffu;
  for (const char ch : data) c = kTable[(c ^ static_cast<uint8_t>(ch)) & 0xff] ^ (c >> 8);
  return c ^ 0xffffffffu;
}

uint32_t MaskCrc32c(uint32_t crc) { return ((crc >> 15) | (crc << 17)) + 0xa282ead8u; }

std::string TfRecordFrame(absl::string_view data) {
  std::string length;
  PutFixed(static_cast<uint64_t>(data.size()), &length);
  std::string out = length;
  PutFixed(MaskCrc32c(Crc32c(length)), &out);
  out.append(data.data(), data.size());
  PutFixed(MaskCrc32c(Crc32c(data)), &out);
  return out;
}

std::string FileVersionEvent(double wall_time) {
  std::string event = EventHeader(wall_time, 0);
  PutBytes(3, "brain.Event:2", &event);
  return event;
}

std::string ScalarsEvent(double wall_time, int64_t step,
                         const std::vector<std::pair<std::string, float>>& scalars) {
  std::string summary;
  for (const auto& [tag, value] : scalars) {
    std::string v;
    PutBytes(1, tag, &v);
    PutFloat(2, value, &v);
    PutBytes(1, v, &summary);  // Summary.value
  }
  std::string event = EventHeader(wall_time, step);
  PutBytes(5, summary, &event);
  return event;
}

std::vector<std::string> RecordScalarFields() {
  return {"mean_return", "test_return",    "lambda",      "baseline", "v_hat",
          "grad_j_norm", "direction_norm", "total_steps", "seconds"};
}

std::vector<std::pair<std::string, float>> RecordScalars(const IterationRecord& r) {
  std::vector<std::pair<std::string, float>> out;
  out.emplace_back("mean_return", static_cast<float>(r.mean_return));
  if (r.test_return.has_value())
    out.emplace_back("test_return", static_cast<float>(*r.test_return));
  out.emplace_back("lambda", static_cast<float>(r.lambda));
  out.emplace_back("baseline", static_cast<float>(r.baseline));
  out.emplace_back("v_hat", static_cast<float>(r.v_hat));
  out.emplace_back("grad_j_norm", static_cast<float>(r.grad_j_norm));
  out.emplace_back("direction_norm", static_cast<float>(r.direction_norm));
  out.emplace_back("total_steps", static_cast<float>(r.total_steps));
  out.emplace_back("seconds", static_cast<float>(r.seconds));
  return out;
}

double UnixSecondsNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

absl::StatusOr<std::unique_ptr<TensorBoardWriter>> TensorBoardWriter::Open(
    const std::string& dir, double wall_time, const std::string& host) {
  if (dir.empty()) {
    return absl::InvalidArgumentError(
        "--tensorboard-dir: a directory is needed with --output tensorboard");
  }
  std::error_code error;
  std::filesystem::create_directories(dir, error);
  if (error) {
    return absl::InvalidArgumentError(
        absl::StrCat("--tensorboard-dir: cannot create ", dir, ": ", error.message()));
  }
  std::unique_ptr<TensorBoardWriter> writer(new TensorBoardWriter);
  writer->path_ = absl::StrCat(dir, "/events.out.tfevents.", static_cast<int64_t>(wall_time), ".",
                               host.empty() ? "localhost" : host);
  writer->out_.open(writer->path_, std::ios::binary | std::ios::trunc);
  if (!writer->out_) {
    return absl::InvalidArgumentError(
        absl::StrCat("--tensorboard-dir: cannot write ", writer->path_));
  }
  if (absl::Status s = writer->Append(FileVersionEvent(wall_time)); !s.ok()) return s;
  return writer;
}

absl::Status TensorBoardWriter::Append(const std::string& event) {
  const std::string frame = TfRecordFrame(event);
  out_.write(frame.data(), static_cast<std::streamsize>(frame.size()));
  if (!out_)
    return absl::InvalidArgumentError(absl::StrCat("--tensorboard-dir: cannot write ", path_));
  return absl::OkStatus();
}

absl::Status TensorBoardWriter::Write(const IterationRecord& record, double wall_time) {
  return Append(ScalarsEvent(wall_time, record.iteration, RecordScalars(record)));
}

absl::Status TensorBoardWriter::Close() {
  out_.flush();
  const bool ok = static_cast<bool>(out_);
  out_.close();
  if (!ok)
    return absl::InvalidArgumentError(absl::StrCat("--tensorboard-dir: cannot write ", path_));
  return absl::OkStatus();
}

}  // namespace rpgpe
