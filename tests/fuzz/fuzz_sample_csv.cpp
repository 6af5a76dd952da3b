// The sample CSV reader on any text: it never crashes; an error says where (source:line); and
// whatever it accepts in the vector form is written back and read again to the same numbers (to the
// 0.001 nT written).
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "calib/sample_csv.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const auto t = magrig::parse_sample_csv(text, "fuzz.csv");
  if (!t) {
    if (t.error().message.rfind("fuzz.csv", 0) != 0) std::abort();
    return 0;
  }
  if (t->scalar_form) return 0;
  for (const auto& r : t->rows)
    if (!r.observation.field_nT.allFinite()) std::abort();
  const auto again = magrig::parse_sample_csv(magrig::write_sample_csv(t->rows), "again.csv");
  if (!again || again->rows.size() != t->rows.size()) std::abort();
  for (std::size_t i = 0; i < t->rows.size(); ++i) {
    const auto d = (again->rows[i].observation.field_nT - t->rows[i].observation.field_nT).norm();
    // Written to 0.001 nT.
    if (!(d <= 1e-3 + 1e-12 * t->rows[i].observation.field_nT.norm())) std::abort();
  }
  return 0;
}
