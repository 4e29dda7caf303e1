// Learning curves for TensorBoard without TensorFlow: `rpgpe history JOB
// --output tensorboard --tensorboard-dir DIR` (and `rpgpe local ... --output
// tensorboard --tensorboard-dir DIR`) write DIR/events.out.tfevents.<unix
// seconds>.<host>, the file name TensorBoard looks for.
//
// The file is a TFRecord stream: each record is
//   uint64 length (little endian) | uint32 masked_crc32c(length bytes)
//   | data (length bytes)          | uint32 masked_crc32c(data)
// where masked_crc32c(x) = ((c >> 15) | (c << 17)) + 0xa282ead8 (mod 2^32)
// for c = CRC-32C (Castagnoli, reflected polynomial 0x82f63b78) of x.
// Each record's data is a serialized tensorflow.Event
// (tensorflow/core/util/event.proto, summary.proto), of which we write the
// fields
//   Event   { double wall_time = 1; int64 step = 2; string file_version = 3;
//             Summary summary = 5; }
//   Summary { repeated Value value = 1; }
//   Value   { string tag = 1; float simple_value = 2; }
// encoded by hand (proto3: fields at their default value are left out).
// The first event carries file_version "brain.Event:2"; then one event per
// iteration, step = the iteration, with one scalar per value (ScalarTags()).
#ifndef RPGPE_CLIENT_OUTPUT_TENSORBOARD_H_
#define RPGPE_CLIENT_OUTPUT_TENSORBOARD_H_

#include <cstdint>
#include <fstream>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/trainer.h"

namespace rpgpe {

// CRC-32C (Castagnoli) of `data`: Crc32c("123456789") = 0xE3069283.
uint32_t Crc32c(absl::string_view data);
// TFRecord's masked CRC: ((crc >> 15) | (crc << 17)) + 0xa282ead8.
uint32_t MaskCrc32c(uint32_t crc);

// One TFRecord frame around `data`.
std::string TfRecordFrame(absl::string_view data);

// A serialized Event: the file-version event, and a summary event of
// (tag, value) scalars at `step`.
std::string FileVersionEvent(double wall_time);
std::string ScalarsEvent(double wall_time, int64_t step,
                         const std::vector<std::pair<std::string, float>>& scalars);

// The scalars of one iteration record, by tag: mean_return, test_return
// (only when the record has one), lambda, baseline, v_hat, grad_j_norm,
// direction_norm, total_steps, seconds.
std::vector<std::pair<std::string, float>> RecordScalars(const IterationRecord& record);
// The IterationRecord fields RecordScalars reads (for a history field mask).
std::vector<std::string> RecordScalarFields();

class TensorBoardWriter {
 public:
  // Creates `dir` (and its parents) when missing and opens
  // dir/events.out.tfevents.<floor(wall_time)>.<host> for writing, then
  // writes the file-version event. InvalidArgument naming
  // --tensorboard-dir when the directory cannot be made or the file not
  // written.
  static absl::StatusOr<std::unique_ptr<TensorBoardWriter>> Open(const std::string& dir,
                                                                 double wall_time,
                                                                 const std::string& host);

  // Appends the record's scalars as one event stamped `wall_time`.
  absl::Status Write(const IterationRecord& record, double wall_time);
  // Flushes and closes; an error when anything failed to be written.
  absl::Status Close();

  const std::string& path() const { return path_; }

 private:
  TensorBoardWriter() = default;
  absl::Status Append(const std::string& event);
  std::string path_;
  std::ofstream out_;
};

// Now, in seconds since the Unix epoch (an event's wall_time).
double UnixSecondsNow();

}  // namespace rpgpe

#endif  // RPGPE_CLIENT_OUTPUT_TENSORBOARD_H_
