#pragma once
// An ACUTROL3000-style rate-table controller's command interpreter, written from the command
// subset of Acutronic's TM-8004 as docs/simulator.md lists it, not from drivers/: ASCII lines
// ended by LF; commands chained with ';'; headers case-insensitive and abbreviable to any prefix
// of each keyword (`:R:P? 1` is `:Read:Position? 1`); axes 1–3 = yaw, pitch, roll.
//   :Interlock:Close n   :Interlock:Open n (a soft abort: the axis decelerates and is released)
//   :Interlock:Reset     (clears latched faults and the e-stop)
//   :Mode:Position n     :Mode:Off n (a controlled stop)
//   :Demand:Position n,deg
//   :Limit:Rate P,n,deg_s   :Limit:Acceleration P,n,deg_s2
//   :Read:Position? n    :Read:Rate? n    :Query:Error?    *IDN?    *CLS
// Settings never reply. Errors are queued (at most 16; then −350) and read one at a time with
// :Query:Error? as `code,"text"`, `0,"No error"` when empty; a command in error ends its line.
// Strict where the manual is: a demand with the axis' interlock open or outside position mode is
// −221 and moves nothing, a demand beyond the axis' limits −222. An axis that faults (a drive
// fault, a limit switch) opens its own interlock and queues a device error naming it.
#include <array>
#include <deque>
#include <string>
#include <string_view>
#include <utility>

#include "sim/turntable_model.hpp"

namespace magrig::sim {

class AcutrolEmulator {
 public:
  explicit AcutrolEmulator(TurntableModel& table) : table_(table) {}

  // One line as received, without its LF; the reply line with its LF when the line held
  // queries, else "".
  std::string line(std::string_view text);
  // The controller's power-on state (after a restart): interlocks open, modes off, the error
  // queue empty. The mechanics stay where they are.
  void power_on();

  bool interlock_closed(int axis) const { return closed_[static_cast<size_t>(axis)]; }
  std::size_t errors_queued() const { return errors_.size(); }

 private:
  // One command: its reply appended to `replies` when it is a query; false when it failed (the
  // error queued).
  bool command(std::string_view cmd, std::string& replies);
  void error(int code, std::string text);
  void report_faults();  // queue each axis' new fault once, and open its interlock
  void release(int axis);

  TurntableModel& table_;
  std::array<bool, 3> closed_{false, false, false};
  std::array<bool, 3> position_mode_{false, false, false};
  std::array<bool, 3> fault_reported_{false, false, false};
  std::deque<std::pair<int, std::string>> errors_;
};

}  // namespace magrig::sim
