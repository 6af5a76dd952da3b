// The ASCII-line magnetometer parser on any line, with separators and columns chosen by the
// input: it never crashes and every field it returns is finite.
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "drivers/ascii_line.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 4) return 0;
  magrig::drivers::AsciiLineConfig c;
  static constexpr char kSeparators[] = {',', ' ', ';', '\t'};
  c.separator = kSeparators[data[0] % 4];
  c.columns = {data[1] % 8, data[2] % 8, data[3] % 8};
  c.scale_to_nT = 100000.0;  // gauss → nT: scaling must not overflow silently
  const std::string_view line(reinterpret_cast<const char*>(data) + 4, size - 4);
  if (auto v = magrig::drivers::parse_ascii_line(line, c); v && !v->allFinite()) std::abort();
  return 0;
}
