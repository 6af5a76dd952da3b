// The job-spec parser (SUBMIT's "spec") on any JSON: a spec is accepted or refused with a message
// naming the field; an accepted one is within the turntable's limits, has enough poses for its
// method, and reads back from its own JSON to the same spec.
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "config/daemon_config.hpp"
#include "daemon/job_spec.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace magrig;
  static const daemon::Schedules kSchedules = {
      {"four", {{0, 0, 0}, {90, 10, 0}, {180, -10, 5}, {270, 0, -5}}}};
  // A configuration as magrigd reads one: its drivers (and so the rig's reach) come from the
  // registry, which a default-constructed DaemonConfig does not have.
  static const config::DaemonConfig kConfig = *config::parse_daemon_config(
      {{"magnetometer", {{"driver", "hmr2300"}, {"transport", "tcp"}, {"port", 1}}}});
  const auto j = nlohmann::json::parse(std::string_view(reinterpret_cast<const char*>(data), size),
                                       nullptr, false);
  if (j.is_discarded()) return 0;
  const auto spec = daemon::parse_job_spec(j, kSchedules, kConfig);
  if (!spec) {
    if (spec.error().empty()) std::abort();
    return 0;
  }
  const std::size_t needed = spec->method == Method::vector ? 6 : 9;
  if (spec->attitudes.size() < needed) std::abort();
  for (const auto* list : {&spec->attitudes, &spec->validation})
    for (const auto& a : *list) {
      const double v[3] = {a.yaw_deg, a.pitch_deg, a.roll_deg};
      for (int n = 0; n < 3; ++n) {
        const auto& l = kConfig.turntable.rig().axes[static_cast<std::size_t>(n)];
        if (!(v[n] >= l.min_deg && v[n] <= l.max_deg)) std::abort();
      }
    }
  // What SUBMITTED echoes is itself a valid spec for the same job.
  const auto again = daemon::parse_job_spec(spec->to_json(), kSchedules, kConfig);
  if (!again || again->attitudes.size() != spec->attitudes.size() ||
      again->sessions != spec->sessions || again->samples_per_pose != spec->samples_per_pose)
    std::abort();
  return 0;
}
