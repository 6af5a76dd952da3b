#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iterator>

#include "sim/instrument.hpp"

namespace magrig::sim {
namespace {

// 15 000 counts per gauss (100 000 nT).
constexpr double kCountsPerNanotesla = 15000.0 / 100000.0;

class Hmr2300Emulator final : public InstrumentEmulator {
 public:
  Hmr2300Emulator(bool continuous, double now_s, std::string serial)
      : continuous_(continuous), next_due_s_(now_s), serial_(std::move(serial)) {}

  std::string receive(std::string_view bytes, double now_s, const ReadingSource& read) override {
    std::string out;
    for (const char c : bytes) {
      if (c == 0x1B) {  // ESC stops continuous output
        continuous_ = false;
        in_.clear();
        continue;
      }
      if (c == '\n') continue;
      if (c != '\r') {
        if (in_.size() < 64) in_ += c;
        continue;
      }
      std::string cmd;
      cmd.swap(in_);
      out += command(cmd, now_s, read);
    }
    return out;
  }

  std::string due(double now_s, const ReadingSource& read) override {
    std::string out;
    while (continuous_ && next_due_s_ <= now_s) {
      out += encode(read());
      next_due_s_ += 1.0 / rate_;
    }
    return out;
  }

 private:
  std::string command(const std::string& cmd, double now_s, const ReadingSource& read) {
    if (cmd.size() < 3 || cmd[0] != '*' ||
        !(cmd.compare(1, 2, "00") == 0 || cmd.compare(1, 2, "99") == 0))
      return "Re-enter\r";
    const std::string body = cmd.substr(3);
    // The enable is for the next command only, whatever that command is.
    const bool enabled = write_enabled_;
    write_enabled_ = false;
    if (body == "WE") {
      write_enabled_ = true;
      return "OK\r";
    }
    if (is_write_command(body) && !enabled) return "WE_OFF\r";
    if (body.rfind("R=", 0) == 0) {
      const int rate = std::atoi(body.c_str() + 2);
      const int valid[] = {10, 20, 25, 30, 40, 50, 60, 100, 123, 154};
      if (std::find(std::begin(valid), std::end(valid), rate) == std::end(valid))
        return "Re-enter\r";
      rate_ = rate;
      return "OK\r";
    }
    if (body == "A") {
      binary_ = false;
      return "ASCII ON\r";
    }
    if (body == "B") {
      binary_ = true;
      return "BINARY ON\r";
    }
    if (body == "P") return encode(read());
    if (body == "C") {
      continuous_ = true;
      next_due_s_ = now_s;
      return "";
    }
    if (body == "Q")
      return std::string(binary_ ? "BINARY" : "ASCII") + " ON, R=" + std::to_string(rate_) + "\r";
    if (body == "ID=") return "ID= 00\r";
    if (body == "#") return "SER# " + serial_ + "\r";  // the serial number query
    if (is_write_command(body)) return "OK\r";         // accepted; not modelled further
    return "Re-enter\r";
  }

  static bool is_write_command(const std::string& body) {
    for (const char* w : {"R=", "ZN", "ZF", "TN", "TF", "VN", "VF", "SP", "RST", "!BR=", "ID="})
      if (body.rfind(w, 0) == 0 && !(std::string(w) == "ID=" && body == "ID=")) return true;
    return body == "A" || body == "B";
  }

  std::string encode(const Vec3& h) const {
    int counts[3];
    for (int k = 0; k < 3; ++k)
      counts[k] =
          std::clamp(static_cast<int>(std::lround(h[k] * kCountsPerNanotesla)), -30000, 30000);
    std::string out;
    if (binary_) {
      for (int c : counts) {
        const auto u = static_cast<uint16_t>(static_cast<int16_t>(c));
        out += static_cast<char>(u >> 8);
        out += static_cast<char>(u & 0xFF);
      }
      return out + '\r';
    }
    // Per axis: sign column, counts with a thousands comma right-aligned in 6, two spaces.
    for (int c : counts) {
      const int a = std::abs(c);
      char digits[24];
      if (a >= 1000)
        std::snprintf(digits, sizeof digits, "%d,%03d", a / 1000, a % 1000);
      else
        std::snprintf(digits, sizeof digits, "%d", a);
      char field[40];
      std::snprintf(field, sizeof field, "%c%6s  ", c < 0 ? '-' : ' ', digits);
      out += field;
    }
    return out + '\r';
  }

  std::string in_;
  bool binary_ = false, continuous_ = false, write_enabled_ = false;
  int rate_ = 20;
  double next_due_s_ = 0;
  std::string serial_;
};

}  // namespace

std::unique_ptr<InstrumentEmulator> make_hmr2300(bool continuous_at_power_up, double now_s,
                                                 std::string serial) {
  return std::make_unique<Hmr2300Emulator>(continuous_at_power_up, now_s, std::move(serial));
}

}  // namespace magrig::sim
