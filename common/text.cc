#include "common/text.h"

#include <algorithm>

#include "absl/strings/str_cat.h"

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

}  // namespace rpgpe
