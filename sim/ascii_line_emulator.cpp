#include <cstdio>

#include "sim/instrument.hpp"

namespace magrig::sim {
namespace {

class AsciiLineEmulator final : public InstrumentEmulator {
 public:
  AsciiLineEmulator(bool free_running, double rate_hz, double now_s)
      : free_running_(free_running),
        streaming_(free_running),
        rate_hz_(free_running ? rate_hz : 10.0),
        next_due_s_(now_s) {}

  std::string receive(std::string_view bytes, double now_s, const ReadingSource& read) override {
    std::string out;
    for (const char c : bytes) {
      if (c != '\r' && c != '\n') {
        if (in_.size() < 64) in_ += c;
        continue;
      }
      std::string cmd;
      cmd.swap(in_);
      if (cmd == "D") {
        out += encode(read());
      } else if (cmd == "S1") {
        if (!streaming_) next_due_s_ = now_s;
        streaming_ = true;
      } else if (cmd == "S0") {
        if (!free_running_) streaming_ = false;
      } else if (!cmd.empty()) {
        out += "?\r\n";
      }
    }
    return out;
  }

  std::string due(double now_s, const ReadingSource& read) override {
    std::string out;
    while (streaming_ && next_due_s_ <= now_s) {
      out += encode(read());
      next_due_s_ += 1.0 / rate_hz_;
    }
    return out;
  }

 private:
  static std::string encode(const Vec3& h) {
    char line[128];
    std::snprintf(line, sizeof line, "%+.0f,%+.0f,%+.0f,%.0f\r\n", h.x(), h.y(), h.z(), h.norm());
    return line;
  }
  bool free_running_, streaming_;
  double rate_hz_, next_due_s_;
  std::string in_;
};

}  // namespace

std::unique_ptr<InstrumentEmulator> make_ascii_line(bool free_running, double stream_rate_hz,
                                                    double now_s) {
  return std::make_unique<AsciiLineEmulator>(free_running, stream_rate_hz, now_s);
}

}  // namespace magrig::sim
