// The `magnetometer` section for an instrument that prints one line per reading
// (docs/configuration.md), and the driver the registry makes of it.
#include "drivers/ascii_line.hpp"

namespace magrig::drivers {

Result<std::shared_ptr<const MagnetometerDriver>, std::string> configure_ascii_line(
    protocol::Reader& r) {
  AsciiLineConfig c;
  read_link_config(r, c.link);
  r.text("poll_command", c.poll_command);
  r.text("start_command", c.start_command);
  r.text("stop_command", c.stop_command);
  std::string sep(1, c.separator);
  r.text("separator", sep);
  if (sep.size() != 1)
    r.fail("separator", "must be one character, got \"" + sep + "\"");
  else
    c.separator = sep[0];
  r.number("scale_to_nT", c.scale_to_nT, -1e12, 1e12);
  r.number("resolution_nT", c.resolution_nT, 1e-6, 1e6);
  r.number("sample_rate_hz", c.sample_rate_hz, 1e-3, 1e4);
  if (const auto* cols = r.value("columns")) {
    if (!cols->is_array() || cols->size() != 3 || !(*cols)[0].is_number_integer() ||
        !(*cols)[1].is_number_integer() || !(*cols)[2].is_number_integer())
      r.fail("columns", "must be three whole numbers (fields of x, y, z)");
    else
      for (size_t k = 0; k < 3; ++k) {
        const auto& v = (*cols)[k];
        if (v.is_number_unsigned() ? v.get<std::uint64_t>() > 63 : v.get<std::int64_t>() < 0)
          r.fail("columns", "each must be 0–63, got " + v.dump());
        else
          c.columns[k] = v.get<int>();
      }
  }
  if (auto e = r.finish()) return *e;
  if (auto e = c.validate()) return *e;
  return std::shared_ptr<const MagnetometerDriver>(
      std::make_shared<ConfiguredMagnetometer<AsciiLineMagnetometer, AsciiLineConfig>>(
          c, c.sample_rate_hz));
}

}  // namespace magrig::drivers
