#pragma once
// A session's two phases by name, shared by the runner, the store and magrigctl: the strings are
// docs/api.md's and the store's, written and read only through these.
#include <array>
#include <optional>
#include <string_view>

namespace magrig::protocol {

enum class Phase {
  calibration,  // the poses the session's fit is made from
  validation,   // the poses Table 5 checks the fits on, never fitted
};

constexpr std::string_view to_string(Phase p) {
  switch (p) {
    case Phase::calibration:
      return "calibration";
    case Phase::validation:
      return "validation";
  }
  return "?";
}

// In the order a session measures them (and the store lists them).
inline constexpr std::array<Phase, 2> kPhases = {Phase::calibration, Phase::validation};

constexpr std::optional<Phase> parse_phase(std::string_view name) {
  for (Phase p : kPhases)
    if (to_string(p) == name) return p;
  return std::nullopt;
}

}  // namespace magrig::protocol
