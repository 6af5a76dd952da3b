// The `magnetometer` section for the Honeywell HMR2300 (docs/configuration.md), and the driver
// the registry makes of it.
#include "drivers/hmr2300.hpp"

namespace magrig::drivers {
namespace {

class Hmr2300Driver final : public MagnetometerDriver {
 public:
  explicit Hmr2300Driver(Hmr2300Config c) : config_(std::move(c)) {}
  double sample_rate_hz() const override { return config_.rate_sps; }
  std::unique_ptr<Magnetometer> make() const override { return std::make_unique<Hmr2300>(config_); }

 private:
  Hmr2300Config config_;
};

}  // namespace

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
  return std::shared_ptr<const MagnetometerDriver>(std::make_shared<Hmr2300Driver>(c));
}

}  // namespace magrig::drivers
