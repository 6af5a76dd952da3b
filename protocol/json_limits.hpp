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

// Calls on(c, i) for each byte of the text outside JSON strings (the quotes themselves
// included), and on_string() for each byte inside one. One pass, no allocation; on returning
// false the walk stops.
template <typename Outside, typename Inside>
inline void walk_json_text(std::string_view text, Outside on, Inside on_string) {
  bool in_string = false, escaped = false;
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (in_string) {
      on_string();
      if (escaped)
        escaped = false;
      else if (c == '\\')
        escaped = true;
      else if (c == '"')
        in_string = false;
      continue;
    }
    if (c == '"') in_string = true;
    if (!on(c, i)) return;
  }
}

// "" when the text nests at most max_depth arrays/objects deep (brackets inside strings do not
// count), else what is wrong and where.
inline std::optional<std::string> json_too_deep(std::string_view text,
                                                int max_depth = kMaxJsonDepth) {
  int depth = 0;
  std::optional<std::string> why;
  walk_json_text(
      text,
      [&](char c, std::size_t i) {
        if (c == '[' || c == '{') {
          if (++depth > max_depth) {
            why = "nested deeper than " + std::to_string(max_depth) + " levels (at byte " +
                  std::to_string(i) + ")";
            return false;
          }
        } else if ((c == ']' || c == '}') && depth > 0) {
          --depth;
        }
        return true;
      },
      [] {});
  return why;
}

// What parsing the text into nlohmann::json may cost at most, in bytes, from one pass over it:
// a value (counted at each bracket and comma outside strings) 64 bytes (its 16-byte node and an
// array's growth by doubling), an object member (each colon) 128 bytes more (a std::map node
// with its key), a string's content its bytes. A client's bound on what an untrusted server's
// line can cost once parsed: a line's bytes alone do not bound it (16 MiB of "1," are 8 million
// values).
inline std::size_t json_parse_cost_bytes(std::string_view text) {
  constexpr std::size_t kValueBytes = 64, kMemberBytes = 128;
  std::size_t cost = kValueBytes;
  walk_json_text(
      text,
      [&](char c, std::size_t) {
        if (c == ',' || c == '[' || c == '{')
          cost += kValueBytes;
        else if (c == ':')
          cost += kMemberBytes;
        return true;
      },
      [&] { ++cost; });
  return cost;
}

}  // namespace magrig::protocol
