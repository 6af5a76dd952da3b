#include "sim/instrument.hpp"

namespace magrig::sim {
namespace {

std::unique_ptr<InstrumentEmulator> hmr2300(const InstrumentOptions& o, double now_s) {
  return make_hmr2300(o.streams_at_power_up, now_s, o.serial);
}
std::unique_ptr<InstrumentEmulator> ascii_line(const InstrumentOptions& o, double now_s) {
  return make_ascii_line(o.streams_at_power_up, o.stream_rate_hz, now_s);
}

constexpr InstrumentRegistration kInstruments[] = {
    {"hmr2300", hmr2300},
    {"ascii-line", ascii_line},
};

}  // namespace

std::span<const InstrumentRegistration> instrument_emulators() {
  return kInstruments;
}

}  // namespace magrig::sim
