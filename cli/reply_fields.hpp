#pragma once
// Whole-number fields of magrigd's replies, read without trusting the server. nlohmann's
// get<int>() of a number such as 1e65 (what a long run of digits parses to) is a float-to-integer
// conversion out of range, which is undefined behaviour; these refuse anything but a whole number
// that fits, with nlohmann's type_error, which magrigctl turns into "unusable daemon" (exit 4).
#include <cstdint>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>

namespace magrig::cli {

inline long whole_number(const nlohmann::json& v, const char* what) {
  const bool fits = (v.is_number_unsigned() &&
                     v.get<std::uint64_t>() <= std::uint64_t(std::numeric_limits<long>::max())) ||
                    (v.is_number_integer() && !v.is_number_unsigned());
  if (!fits)
    throw nlohmann::json::type_error::create(
        302, std::string(what) + " must be a whole number, got " + v.dump(), nullptr);
  return v.get<long>();
}

// obj[key] as a whole number; `fallback` when the key is absent.
inline long whole_number_or(const nlohmann::json& obj, const char* key, long fallback) {
  const auto it = obj.find(key);
  return it == obj.end() ? fallback : whole_number(*it, key);
}

inline long whole_number_at(const nlohmann::json& obj, const char* key) {
  return whole_number(obj.at(key), key);
}

}  // namespace magrig::cli
