#include "common/text.h"

#include <algorithm>
#include <cstdint>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace rpgpe {

std::string QuoteForMessage(absl::string_view text) {
  constexpr size_t kShown = 64;
  std::string out = "'";
  for (size_t i = 0; i < text.size() && i < kShown; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    out.push_back(c >= 0x20 && c < 0x7f ? static_cast<char>(c) : '?');
  }
  if (text.size() > kShown) return absl::StrCat(out, "...' (", text.size(), " bytes)");
  return out + "'";
}

std::string SanitizeForLog(absl::string_view text, size_t max_length) {
  std::string out;
  out.reserve(std::min(text.size(), max_length) + 3);
  for (size_t i = 0; i < text.size() && i < max_length; ++i) {
    const auto c = static_cast<unsigned char>(text[i]);
    out.push_back(c >= 0x20 && c < 0x7f ? static_cast<char>(c) : '?');
  }
  if (text.size() > max_length) out += "...";
  return out;
}

size_t Utf8SequenceLength(absl::string_view text, size_t i) {
  const auto byte = [&](size_t k) { return static_cast<unsigned char>(text[k]); };
  const unsigned char lead = byte(i);
  if (lead < 0x80) return 1;
  size_t length;
  uint32_t code;
  if (lead >= 0xc2 && lead <= 0xdf) {
    length = 2;
    code = lead & 0x1fu;
  } else if (lead >= 0xe0 && lead <= 0xef) {
    length = 3;
    code = lead & 0x0fu;
  } else if (lead >= 0xf0 && lead <= 0xf4) {
    length = 4;
    code = lead & 0x07u;
  } else {
    return 0;  // a continuation byte, an overlong lead (0xc0, 0xc1) or past U+10FFFF
  }
  if (i + length > text.size()) return 0;
  for (size_t k = 1; k < length; ++k) {
    if ((byte(i + k) & 0xc0u) != 0x80u) return 0;
    code = (code << 6) | (byte(i + k) & 0x3fu);
  }
  static constexpr uint32_t kSmallest[] = {0, 0, 0x80, 0x800, 0x10000};
  if (code < kSmallest[length] || code > 0x10ffff || (code >= 0xd800 && code <= 0xdfff)) return 0;
  return length;
}

namespace {

// The code point of the well-formed sequence of `length` bytes at `s`.
uint32_t DecodeUtf8(const char* s, size_t length) {
  const auto u = [&](size_t k) { return static_cast<unsigned char>(s[k]); };
  if (length == 1) return u(0);
  uint32_t code = u(0) & (length == 2 ? 0x1fu : length == 3 ? 0x0fu : 0x07u);
  for (size_t k = 1; k < length; ++k) code = (code << 6) | (u(k) & 0x3fu);
  return code;
}

// Code points that are not control characters to Unicode's general category
// but reorder or break a line as a terminal or a log viewer shows it.
bool IsInvisibleLayoutControl(uint32_t code) {
  return (code >= 0x80 && code <= 0x9f) || code == 0x061c || code == 0x200e || code == 0x200f ||
         (code >= 0x202a && code <= 0x202e) || (code >= 0x2066 && code <= 0x2069) ||
         code == 0x2028 || code == 0x2029;
}

}  // namespace

std::string EscapeForLog(absl::string_view text, size_t max_bytes, bool* cut) {
  std::string out;
  out.reserve(std::min(text.size(), max_bytes));
  size_t i = 0;
  while (i < text.size()) {
    const auto c = static_cast<unsigned char>(text[i]);
    std::string piece;
    size_t used = 1;
    if (c == '\\') {
      piece = "\\\\";
    } else if (c >= 0x20 && c < 0x7f) {
      piece = std::string(1, static_cast<char>(c));
    } else if (const size_t length = c >= 0x80 ? Utf8SequenceLength(text, i) : 0; length == 0) {
      piece = absl::StrFormat("\\x%02x", c);
    } else if (const uint32_t code = DecodeUtf8(text.data() + i, length);
               IsInvisibleLayoutControl(code)) {
      piece = absl::StrFormat("\\u{%04x}", code);
      used = length;
    } else {
      piece = std::string(text.substr(i, length));
      used = length;
    }
    if (out.size() + piece.size() > max_bytes) break;
    out += piece;
    i += used;
  }
  if (cut != nullptr) *cut = i < text.size();
  return out;
}

}  // namespace rpgpe
