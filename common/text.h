// Text from outside (a user's value, a worker's message, an environment's
// error) made safe to echo: shortened for error messages, stripped of
// control bytes for log lines. The ground floor: abseil only, so every room
// (the numerical core, the services, the CLI) can use it.
#ifndef RPGPE_COMMON_TEXT_H_
#define RPGPE_COMMON_TEXT_H_

#include <cstddef>
#include <string>

#include "absl/strings/string_view.h"

namespace rpgpe {

// "'text'" for short text; the first 64 bytes, "...'" and the length for
// longer text; non-printable bytes as '?'.
std::string QuoteForMessage(absl::string_view text);

// `text` safe for a log line: printable ASCII kept, every other byte
// (newlines, escapes, UTF-8) as '?', at most `max_length` bytes (then
// "...").
std::string SanitizeForLog(absl::string_view text, size_t max_length = 256);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_TEXT_H_
