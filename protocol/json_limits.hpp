#pragma once
// Limits every JSON input path holds to before parsing (API requests, the configuration,
// schedules): nesting deeper than kMaxJsonDepth is refused, so no input can exhaust the stack of
// the parser, the serialiser or the destructor, whatever api.max_request_bytes allows.
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>

namespace magrig::protocol {

inline constexpr int kMaxJsonDepth = 64;

// "" when the text nests at most max_depth arrays/objects deep (brackets inside strings do not
// count), else what is wrong and where. One pass, no allocation.
inline std::optional<std::string> json_too_deep(std::string_view text,
                                                int max_depth = kMaxJsonDepth) {
  int depth = 0;
  bool in_string = false, escaped = false;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      if (escaped)
        escaped = false;
      else if (c == '\\')
        escaped = true;
      else if (c == '"')
        in_string = false;
      continue;
    }
    if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > max_depth)
        return "nested deeper than " + std::to_string(max_depth) + " levels (at byte " +
               std::to_string(i) + ")";
    } else if ((c == ']' || c == '}') && depth > 0) {
      --depth;
    }
  }
  return std::nullopt;
}

}  // namespace magrig::protocol
