#pragma once
// magrigd's log: journald's native protocol when systemd connects stderr to the journal, with
// priorities it understands and fields a query can select by (journalctl -u magrigd JOB=3
// POSE=7); else stderr with "level: " prefixes, as before.
#include <spdlog/sinks/sink.h>
#include <memory>
#include <string>

namespace magrig::daemon {

// What the current thread is working on: a log line carries it as JOB=, SESSION=, PHASE=,
// POSE= (fields left empty or 0 are not sent).
struct LogFields {
  long job = 0;
  std::string session, phase;
  int pose = 0;  // 1-based, as the events number poses
};

// Sets the thread's fields for its lifetime; the previous ones come back after.
class LogScope {
 public:
  explicit LogScope(LogFields fields);
  ~LogScope();
  LogScope(const LogScope&) = delete;
  LogScope& operator=(const LogScope&) = delete;
  static const LogFields& current();

 private:
  LogFields saved_;
};

// True when JOURNAL_STREAM names fd 2's device and inode: systemd connected stderr to the
// journal (systemd.exec(5)); a stderr redirected elsewhere by the user is not the journal.
bool stderr_is_journal();

// The journal sink when stderr_is_journal(), else stderr. A line the journal refuses (journald
// not running) is written to stderr with its "<N>" priority prefix, which the journal's stream
// reads.
std::shared_ptr<spdlog::sinks::sink> make_log_sink();

}  // namespace magrig::daemon
