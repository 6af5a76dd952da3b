// The `magnetometer` section for the Honeywell HMR2300 (docs/configuration.md), and the driver
// the registry makes of it.
#include "drivers/hmr2300.hpp"

namespace magrig::drivers {

Result<std::shared_ptr<const MagnetometerDriver>, std::string> configure_hmr2300(
    protocol::Reader& r) {
  Hmr2300Config c;
  read_link_config(r, c.link);
  r.integer("device_id", c.device_id, 0, 99);
  r.integer("rate_sps", c.rate_sps, 1, 1000);
  std::string format = "binary";
  r.choice("format", format, {"binary", "ascii"});
  c.format = format == "binary" ? hmr2300::Format::binary : hmr2300::Format::ascii;
  if (auto e = r.finish()) return *e;
  if (auto e = c.validate()) return *e;
  return std::shared_ptr<const MagnetometerDriver>(
      std::make_shared<ConfiguredMagnetometer<Hmr2300, Hmr2300Config>>(c, c.rate_sps));
}

}  // namespace magrig::drivers
