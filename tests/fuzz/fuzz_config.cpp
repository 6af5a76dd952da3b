// The configuration parser on any JSON text: a configuration is accepted or refused with a
// message naming a key; it never throws or crashes.
#include <cstdint>
#include <cstdlib>
#include <string_view>

#include "config/daemon_config.hpp"
#include "drivers/modbus_turntable.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string_view text(reinterpret_cast<const char*>(data), size);
  const auto j = nlohmann::json::parse(text, nullptr, false);
  if (j.is_discarded()) return 0;  // not JSON: load_daemon_config says so before parsing
  const auto c = magrig::config::parse_daemon_config(j);
  if (!c && c.error().empty()) std::abort();
  const auto t = magrig::drivers::parse_modbus_turntable(j, "turntable");
  if (!t && t.error().empty()) std::abort();
  return 0;
}
