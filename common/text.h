// Text from outside (a user's value, a worker's message, an environment's
// error, a plugin's output) made safe to echo: shortened for error
// messages, stripped of control bytes for log lines, or escaped reversibly
// for a log line that keeps what it can. The ground floor: abseil only, so
// every room (the numerical core, the services, the CLI) can use it.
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

// The length (1 to 4) of the well-formed UTF-8 sequence that starts at
// text[i], or 0 when none does there (a stray continuation byte, a
// truncated or overlong sequence, a surrogate, a code point past U+10FFFF).
// REQUIRES: i < text.size().
size_t Utf8SequenceLength(absl::string_view text, size_t i);

// `text` as the body of one log line that cannot forge another or drive a
// terminal: printable ASCII and well-formed UTF-8 kept; a backslash as
// "\\"; control bytes (C0 with ESC, CR, LF and TAB; DEL) and bytes of
// ill-formed UTF-8 as "\xNN" (ESC reads \x1b); C1 controls, the bidirectional controls and
// the line and paragraph separators as "\u{XXXX}". The result holds at most
// `max_bytes` bytes (an escape is never cut); *cut, when not null, says
// whether some of `text` was left out for that.
std::string EscapeForLog(absl::string_view text, size_t max_bytes, bool* cut = nullptr);

}  // namespace rpgpe

#endif  // RPGPE_COMMON_TEXT_H_
