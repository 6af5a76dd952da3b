#include "fleet/pg.hpp"

#include <sys/socket.h>
#include <sys/stat.h>

#include <cerrno>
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
  PGconn* c = PQconnectdbParams(keys.data(), values.data(), 1);
  if (!c) return std::string("PostgreSQL: out of memory for a connection");
  std::unique_ptr<PgConnection> conn(new PgConnection(c));
  if (PQstatus(c) != CONNECTION_OK) return conn->error("cannot connect");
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

PgResultOr<PgResult> PgConnection::exec(const std::string& sql) {
  PgResult r(PQexec(conn_, sql.c_str()));
  const auto st = PQresultStatus(r.get());
  if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK) return error("'" + sql.substr(0, 60) + "'");
  return r;
}

PgResultOr<PgResult> PgConnection::exec(const std::string& sql,
                                        const std::vector<std::optional<std::string>>& params) {
  std::vector<const char*> values;
  for (const auto& p : params) values.push_back(p ? p->c_str() : nullptr);
  PgResult r(PQexecParams(conn_, sql.c_str(), static_cast<int>(values.size()), nullptr,
                          values.data(), nullptr, nullptr, 0));
  const auto st = PQresultStatus(r.get());
  if (st != PGRES_COMMAND_OK && st != PGRES_TUPLES_OK) return error("'" + sql.substr(0, 60) + "'");
  return r;
}

PgResultOr<long> PgConnection::copy_in(const std::string& copy_sql,
                                       const std::function<bool(std::string& rows)>& next) {
  {
    PgResult r(PQexec(conn_, copy_sql.c_str()));
    if (PQresultStatus(r.get()) != PGRES_COPY_IN) return error("'" + copy_sql.substr(0, 60) + "'");
  }
  std::string rows;
  bool more = true;
  while (more) {
    rows.clear();
    more = next(rows);
    if (!rows.empty() && PQputCopyData(conn_, rows.data(), static_cast<int>(rows.size())) != 1)
      return error("sending rows for '" + copy_sql.substr(0, 40) + "'");
  }
  if (PQputCopyEnd(conn_, nullptr) != 1) return error("ending '" + copy_sql.substr(0, 40) + "'");
  PgResult r(PQgetResult(conn_));
  if (PQresultStatus(r.get()) != PGRES_COMMAND_OK) return error("'" + copy_sql.substr(0, 60) + "'");
  const long count = std::atol(PQcmdTuples(r.get()));
  while (PGresult* rest = PQgetResult(conn_)) PQclear(rest);
  return count;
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
