#include "daemon/journal_log.hpp"

#include <sys/stat.h>
#include <sys/uio.h>
#include <syslog.h>
#include <systemd/sd-journal.h>

#include <spdlog/sinks/base_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <cstdio>
#include <cstdlib>
#include <mutex>
#include <vector>

namespace magrig::daemon {
namespace {

thread_local LogFields t_fields;

// Where libsystemd sends journal entries (sd_journal_sendv; systemd-journald.socket).
constexpr const char* kJournalSocket = "/run/systemd/journal/socket";

int priority_of(spdlog::level::level_enum level) {
  switch (level) {
    case spdlog::level::trace:
    case spdlog::level::debug:
      return LOG_DEBUG;
    case spdlog::level::info:
      return LOG_INFO;
    case spdlog::level::warn:
      return LOG_WARNING;
    case spdlog::level::err:
      return LOG_ERR;
    case spdlog::level::critical:
      return LOG_CRIT;
    case spdlog::level::off:
    case spdlog::level::n_levels:
      return LOG_INFO;
  }
  return LOG_INFO;
}

// spdlog's own systemd_sink sends MESSAGE and PRIORITY only; the fields of the thread's work
// need a sink of our own.
class JournalSink final : public spdlog::sinks::base_sink<std::mutex> {
 protected:
  void sink_it_(const spdlog::details::log_msg& msg) override {
    const int priority = priority_of(msg.level);
    const LogFields& f = LogScope::current();
    std::vector<std::string> fields;
    fields.reserve(7);
    fields.push_back("MESSAGE=" + std::string(msg.payload.data(), msg.payload.size()));
    fields.push_back("PRIORITY=" + std::to_string(priority));
    fields.push_back("SYSLOG_IDENTIFIER=magrigd");
    if (f.job > 0) fields.push_back("JOB=" + std::to_string(f.job));
    if (!f.session.empty()) fields.push_back("SESSION=" + f.session);
    if (!f.phase.empty()) fields.push_back("PHASE=" + f.phase);
    if (f.pose > 0) fields.push_back("POSE=" + std::to_string(f.pose));
    std::vector<iovec> iov;
    iov.reserve(fields.size());
    for (auto& s : fields) iov.push_back({s.data(), s.size()});
    // sd_journal_sendv drops a line silently when the journal's socket is absent (journald
    // not running): then the stream on stderr, which reads "<N>" prefixes, gets it.
    struct stat st {};
    if (::stat(kJournalSocket, &st) == 0 && S_ISSOCK(st.st_mode) &&
        sd_journal_sendv(iov.data(), static_cast<int>(iov.size())) >= 0)
      return;
    std::fprintf(stderr, "<%d>%.*s\n", priority, static_cast<int>(msg.payload.size()),
                 msg.payload.data());
  }
  void flush_() override { std::fflush(stderr); }
};

}  // namespace

LogScope::LogScope(LogFields fields) : saved_(std::move(t_fields)) {
  t_fields = std::move(fields);
}
LogScope::~LogScope() {
  t_fields = std::move(saved_);
}
const LogFields& LogScope::current() {
  return t_fields;
}

bool stderr_is_journal() {
  const char* e = std::getenv("JOURNAL_STREAM");
  if (!e) return false;
  unsigned long long dev = 0, ino = 0;
  if (std::sscanf(e, "%llu:%llu", &dev, &ino) != 2) return false;
  struct stat st {};
  if (::fstat(2, &st) != 0) return false;
  return static_cast<unsigned long long>(st.st_dev) == dev &&
         static_cast<unsigned long long>(st.st_ino) == ino;
}

std::shared_ptr<spdlog::sinks::sink> make_log_sink() {
  if (stderr_is_journal()) return std::make_shared<JournalSink>();
  auto sink = std::make_shared<spdlog::sinks::stderr_color_sink_mt>(spdlog::color_mode::automatic);
  return sink;
}

}  // namespace magrig::daemon
