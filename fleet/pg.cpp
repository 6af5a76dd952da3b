#include "fleet/pg.hpp"

#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>

namespace magrig::fleet {

std::optional<std::string> check_conninfo(const std::string& conninfo) {
  char* err = nullptr;
  PQconninfoOption* opts = PQconninfoParse(conninfo.c_str(), &err);
  if (!opts) {
    std::string why = err ? err : "cannot be read";
    PQfreemem(err);
    while (!why.empty() && (why.back() == '\n' || why.back() == ' ')) why.pop_back();
    return why;
  }
  std::optional<std::string> why;
  for (PQconninfoOption* o = opts; o->keyword; ++o)
    if (o->val && std::string(o->keyword) == "password")
      why = "holds a password; give it in password_file (chmod 600) instead";
  PQconninfoFree(opts);
  return why;
}

PgResultOr<Password> read_password_file(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) return "password file " + path + ": " + std::strerror(errno);
  if (!S_ISREG(st.st_mode)) return "password file " + path + ": not a regular file";
  if (st.st_mode & (S_IRWXG | S_IRWXO)) {
    char mode[8];
    std::snprintf(mode, sizeof mode, "%04o", static_cast<unsigned>(st.st_mode & 07777));
    return "password file " + path + " has mode " + mode +
           ": group or others may read it; chmod 600 it";
  }
  std::ifstream in(path);
  std::string line;
  if (!in || !std::getline(in, line))
    return "password file " + path + ": cannot read a line from it";
  if (!line.empty() && line.back() == '\r') line.pop_back();
  if (line.empty()) return "password file " + path + ": its first line is empty";
  return Password{line};
}

PgResultOr<std::unique_ptr<PgConnection>> PgConnection::open(const PgSettings& s) {
  std::string password;
  if (!s.password_file.empty()) {
    auto p = read_password_file(s.password_file);
    if (!p) return p.error();
    password = p.value().text;
  }
  const std::string timeout = std::to_string(s.connect_timeout_s);
  const std::string user_timeout_ms = std::to_string(s.statement_timeout_s * 1000);
  // Defaults first: the connection string (expanded from dbname) overrides them; the password
  // from its file last.
  std::vector<const char*> keys{
      "connect_timeout",     "application_name", "keepalives",       "keepalives_idle",
      "keepalives_interval", "keepalives_count", "tcp_user_timeout", "dbname"};
  std::vector<const char*> values{
      timeout.c_str(),         s.application_name.c_str(), "1", "10", "5", "3",
      user_timeout_ms.c_str(), s.conninfo.c_str()};
  if (!password.empty()) {
    keys.push_back("password");
    values.push_back(password.c_str());
  }
  keys.push_back(nullptr);
  values.push_back(nullptr);
  PGconn* c = PQconnectStartParams(keys.data(), values.data(), 1);
  if (!c) return std::string("PostgreSQL: out of memory for a connection");
  std::unique_ptr<PgConnection> conn(new PgConnection(c));
  if (PQstatus(c) == CONNECTION_BAD) return conn->error("cannot connect");
  // libpq's non-blocking connect, polled here: the deadline is ours (connect_timeout_s), and a
  // stop is noticed within 100 ms.
  const auto deadline =
      std::chrono::steady_clock::now() + std::chrono::seconds(s.connect_timeout_s);
  for (PostgresPollingStatusType st = PGRES_POLLING_WRITING; st != PGRES_POLLING_OK;) {
    if (st == PGRES_POLLING_FAILED) return conn->error("cannot connect");
    if (s.cancelled && s.cancelled()) return std::string("PostgreSQL: connecting: stopped");
    if (std::chrono::steady_clock::now() > deadline)
      return "PostgreSQL: cannot connect: no answer within " + std::to_string(s.connect_timeout_s) +
             " s (connect_timeout_s)";
    pollfd p{PQsocket(c), static_cast<short>(st == PGRES_POLLING_READING ? POLLIN : POLLOUT), 0};
    const int ready = ::poll(&p, 1, 100);
    if (ready < 0 && errno != EINTR) return conn->error("cannot connect");
    if (ready > 0) st = PQconnectPoll(c);
  }
  PQsetnonblocking(c, 1);
  conn->answer_timeout_s_ = s.statement_timeout_s + 5;  // the server's own timeout comes first
  // The server's notices ("terminating connection due to …") would go to stderr, unlogged; the
  // error that follows them says what matters, in the caller's log.
  PQsetNoticeProcessor(
      c, [](void*, const char*) {}, nullptr);
  std::string setup = "SET statement_timeout = " + std::to_string(s.statement_timeout_s * 1000) +
                      "; SET client_min_messages = warning;";
  if (s.read_only) setup += " SET default_transaction_read_only = on;";
  if (auto r = conn->exec(setup); !r) return r.error();
  return conn;
}

PgConnection::~PgConnection() {
  PQfinish(conn_);
}

std::string PgConnection::error(const std::string& what) const {
  std::string m = PQerrorMessage(conn_);
  while (!m.empty() && (m.back() == '\n' || m.back() == ' ')) m.pop_back();
  for (auto& ch : m)
    if (ch == '\n') ch = ' ';
  return "PostgreSQL: " + what + ": " + (m.empty() ? "no reason given" : m);
}

void PgConnection::arm_deadline() {
  deadline_ = std::chrono::steady_clock::now() +
              std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                  std::chrono::duration<double>(answer_timeout_s_));
}

std::optional<std::string> PgConnection::wait_socket(short events, const std::string& what) {
  for (;;) {
    const auto left = deadline_ - std::chrono::steady_clock::now();
    if (left <= std::chrono::steady_clock::duration::zero()) {
      broken_ = true;
      char b[32];
      std::snprintf(b, sizeof b, "%.0f", answer_timeout_s_);
      return "PostgreSQL: " + what + ": no answer within " + b +
             " s: the server or the network went silent (statement_timeout_s)";
    }
    pollfd p{PQsocket(conn_), events, 0};
    const int ms = static_cast<int>(std::min<long>(
        1000, std::chrono::duration_cast<std::chrono::milliseconds>(left).count() + 1));
    const int n = ::poll(&p, 1, ms);
    if (n > 0) return std::nullopt;
    if (n < 0 && errno != EINTR) return error(what);
  }
}

std::optional<std::string> PgConnection::flush(const std::string& what) {
  for (int f; (f = PQflush(conn_)) != 0;) {
    if (f < 0) return error(what);
    if (auto e = wait_socket(POLLOUT | POLLIN, what)) return e;
    if (!PQconsumeInput(conn_)) return error(what);
  }
  return std::nullopt;
}

PgResultOr<PgResult> PgConnection::results(const std::string& what) {
  if (auto e = flush(what)) return *e;
  std::optional<PgResult> last;
  std::optional<std::string> failure;
  for (;;) {
    while (PQisBusy(conn_)) {
      if (auto e = wait_socket(POLLIN, what)) return *e;
      if (!PQconsumeInput(conn_)) return error(what);
    }
    PGresult* r = PQgetResult(conn_);
    if (!r) break;
    PgResult one(r);
    const auto st = PQresultStatus(r);
    if (st == PGRES_COPY_IN) return one;  // the caller sends the rows
    if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK && !failure) {
      std::string m = PQresultErrorMessage(r);
      while (!m.empty() && (m.back() == '\n' || m.back() == ' ')) m.pop_back();
      for (auto& ch : m)
        if (ch == '\n') ch = ' ';
      failure = "PostgreSQL: " + what + ": " + (m.empty() ? "no reason given" : m);
    }
    last.emplace(std::move(one));
  }
  if (failure) return *failure;
  if (!last) return error(what);
  return std::move(*last);
}

PgResultOr<PgResult> PgConnection::exec(const std::string& sql) {
  const std::string what = "'" + sql.substr(0, 60) + "'";
  arm_deadline();
  if (!PQsendQuery(conn_, sql.c_str())) return error(what);
  return results(what);
}

PgResultOr<PgResult> PgConnection::exec(const std::string& sql,
                                        const std::vector<std::optional<std::string>>& params) {
  const std::string what = "'" + sql.substr(0, 60) + "'";
  std::vector<const char*> values;
  for (const auto& p : params) values.push_back(p ? p->c_str() : nullptr);
  arm_deadline();
  if (!PQsendQueryParams(conn_, sql.c_str(), static_cast<int>(values.size()), nullptr,
                         values.data(), nullptr, nullptr, 0))
    return error(what);
  return results(what);
}

PgResultOr<long> PgConnection::copy_in(const std::string& copy_sql,
                                       const std::function<bool(std::string& rows)>& next) {
  const std::string what = "'" + copy_sql.substr(0, 60) + "'";
  {
    auto r = exec(copy_sql);
    if (!r) return r.error();
    if (PQresultStatus(r.value().get()) != PGRES_COPY_IN) return error(what);
  }
  std::string rows;
  bool more = true;
  while (more) {
    rows.clear();
    more = next(rows);
    // Each page has the whole statement's time again: a large job is many pages.
    arm_deadline();
    for (size_t at = 0; at < rows.size();) {
      const size_t n = std::min<size_t>(rows.size() - at, 1 << 20);
      const int put = PQputCopyData(conn_, rows.data() + at, static_cast<int>(n));
      if (put < 0) return error("sending rows for " + what);
      if (put == 0) {  // libpq's buffer is full: wait until the socket takes more
        if (auto e = wait_socket(POLLOUT, what)) return *e;
        continue;
      }
      at += n;
      if (auto e = flush(what)) return *e;
    }
  }
  for (int end; (end = PQputCopyEnd(conn_, nullptr)) != 1;) {
    if (end < 0) return error("ending " + what);
    if (auto e = wait_socket(POLLOUT, what)) return *e;
  }
  auto r = results(what);
  if (!r) return r.error();
  return std::atol(PQcmdTuples(r.value().get()));
}

PgResultOr<long> PgConnection::copy_in(const std::string& copy_sql, const std::string& rows) {
  return copy_in(copy_sql, [&](std::string& page) {
    page = rows;
    return false;
  });
}

void PgConnection::interrupt() {
  const int fd = PQsocket(conn_);
  if (fd >= 0) ::shutdown(fd, SHUT_RDWR);
}

std::string PgConnection::server_version() const {
  const int v = PQserverVersion(conn_);
  return std::to_string(v / 10000) + "." + std::to_string(v % 10000);
}

void CopyRow::sep() {
  if (!first_) row_ += '\t';
  first_ = false;
}

CopyRow& CopyRow::text(const std::string& v) {
  sep();
  for (char ch : v) switch (ch) {
      case '\\':
        row_ += "\\\\";
        break;
      case '\t':
        row_ += "\\t";
        break;
      case '\n':
        row_ += "\\n";
        break;
      case '\r':
        row_ += "\\r";
        break;
      default:
        row_ += ch;
    }
  return *this;
}

CopyRow& CopyRow::number(double v) {
  if (!std::isfinite(v)) return null();  // not a measurement: stored as unknown
  sep();
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  row_ += buf;
  return *this;
}

CopyRow& CopyRow::integer(long v) {
  sep();
  row_ += std::to_string(v);
  return *this;
}

CopyRow& CopyRow::boolean(bool v) {
  sep();
  row_ += v ? "t" : "f";
  return *this;
}

CopyRow& CopyRow::null() {
  sep();
  row_ += "\\N";
  return *this;
}

void CopyRow::end(std::string& out) {
  out += row_;
  out += '\n';
  row_.clear();
  first_ = true;
}

}  // namespace magrig::fleet
