#include "drivers/registry.hpp"

#include <vector>

#include "drivers/acutrol_turntable.hpp"
#include "drivers/ascii_line.hpp"
#include "drivers/hmr2300.hpp"
#include "drivers/modbus_turntable.hpp"

namespace magrig::drivers {

// One line per driver. A plain list rather than self-registering statics: a static library's
// object that nothing references is left out of the link, and its driver would vanish silently.
namespace {
constexpr TurntableRegistration kTurntables[] = {
    {"modbus", configure_modbus_turntable},
    {"acutrol", configure_acutrol_turntable},
};
constexpr MagnetometerRegistration kMagnetometers[] = {
    {"hmr2300", configure_hmr2300},
    {"ascii-line", configure_ascii_line},
};

template <typename Driver>
Result<std::shared_ptr<const Driver>, std::string> configure(
    std::span<const Registration<Driver>> drivers, protocol::Reader& section, std::string& name) {
  std::vector<std::string> names;
  for (const auto& d : drivers) names.emplace_back(d.name);
  name = names.front();
  section.choice("driver", name, names);
  if (auto e = section.error()) return *e;
  for (const auto& d : drivers)
    if (name == d.name) return d.configure(section);
  return section.path() + ".driver: no driver " + name;  // choice() has refused it already
}
}  // namespace

std::vector<protocol::Reader> read_axis_limits(protocol::Reader& r,
                                               std::array<AxisLimits, 3>& limits) {
  auto axes = r.objects("axes", 3);
  for (size_t n = 0; n < axes.size(); ++n) {
    auto& a = limits[n];
    const double tilt_max = n == 0 ? 720 : 90;  // yaw may turn twice around; pitch and roll tilt
    axes[n].number("min_deg", a.min_deg, -tilt_max, tilt_max);
    axes[n].number("max_deg", a.max_deg, -tilt_max, tilt_max);
    axes[n].number("rate_deg_per_s", a.rate_deg_per_s, 1e-3, 1000);
    axes[n].number("acceleration_deg_per_s2", a.acceleration_deg_per_s2, 1e-3, 10000);
  }
  return axes;
}

std::span<const TurntableRegistration> turntable_drivers() {
  return kTurntables;
}
std::span<const MagnetometerRegistration> magnetometer_drivers() {
  return kMagnetometers;
}

Result<std::shared_ptr<const TurntableDriver>, std::string> configure_turntable(
    protocol::Reader& section, std::string& name) {
  return configure(turntable_drivers(), section, name);
}
Result<std::shared_ptr<const MagnetometerDriver>, std::string> configure_magnetometer(
    protocol::Reader& section, std::string& name) {
  return configure(magnetometer_drivers(), section, name);
}

}  // namespace magrig::drivers
