#pragma once
// A connection to the lab's PostgreSQL through libpq, and its results, as owned values. Every
// failure is a returned message in libpq's words (what, and the server's reason), never the
// password: that comes only from a file that neither group nor others can read.
#include <libpq-fe.h>

#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "calib/result.hpp"

namespace magrig::fleet {

template <typename T>
using PgResultOr = Result<T, std::string>;

// How to reach the server: libpq's own connection string (host, port, dbname, user, sslmode,
// sslrootcert, …; the PG* environment fills what it leaves out) and, apart, a password file.
struct PgSettings {
  std::string conninfo;
  std::string password_file;  // empty: none (trust, peer, a client certificate, ~/.pgpass)
  std::string application_name = "magrig";
  // Every transaction read-only (magrigctl fleet): a mistyped query cannot change a thing.
  bool read_only = false;
  // Connect, and each statement, give up after these (a server that vanished from the network
  // must not hold a thread for the kernel's 15 minutes of retransmissions).
  int connect_timeout_s = 10;
  int statement_timeout_s = 60;
  // Asked every 100 ms while connecting: true gives up at once (magrigd stopping), so a server
  // that went silent mid-handshake never holds a stop for connect_timeout_s.
  std::function<bool()> cancelled;
};

// Whether libpq can read this connection string, and that it holds no password (one belongs
// in password_file, never in a configuration others may read or a log); the reason if not.
std::optional<std::string> check_conninfo(const std::string& conninfo);

// The password in the file (its first line), refused when the file is group- or world-readable
// ("chmod 600") or cannot be read, each naming the file.
struct Password {
  std::string text;
};
PgResultOr<Password> read_password_file(const std::string& path);

// A result that clears itself.
class PgResult {
 public:
  explicit PgResult(PGresult* r) : r_(r, PQclear) {}
  PGresult* get() const { return r_.get(); }
  int rows() const { return PQntuples(r_.get()); }
  bool null(int row, int col) const { return PQgetisnull(r_.get(), row, col); }
  std::string text(int row, int col) const { return PQgetvalue(r_.get(), row, col); }

 private:
  std::unique_ptr<PGresult, decltype(&PQclear)> r_;
};

class PgConnection {
 public:
  static PgResultOr<std::unique_ptr<PgConnection>> open(const PgSettings& settings);
  ~PgConnection();
  PgConnection(const PgConnection&) = delete;
  PgConnection& operator=(const PgConnection&) = delete;

  // One statement, or several without parameters; the error says which failed and why.
  PgResultOr<PgResult> exec(const std::string& sql);
  // One statement with $1… as text parameters (std::nullopt: SQL NULL).
  PgResultOr<PgResult> exec(const std::string& sql,
                            const std::vector<std::optional<std::string>>& params);
  // COPY … FROM STDIN, its rows in COPY's text format (CopyRow builds them) from `next`, called
  // until it returns false: a page at a time, so a job of 10⁶ readings is never all in memory.
  PgResultOr<long> copy_in(const std::string& copy_sql,
                           const std::function<bool(std::string& rows)>& next);
  // The same with every row at once, for tables a job has few rows of.
  PgResultOr<long> copy_in(const std::string& copy_sql, const std::string& rows);
  // False once the link failed, or a statement got no answer in time (the link is then
  // unusable: what it would answer next is not known).
  bool ok() const { return !broken_ && PQstatus(conn_) == CONNECTION_OK; }
  // From another thread: shut the socket, so a call blocked on a vanished server returns (with
  // an error) now. The connection is useless afterwards.
  void interrupt();
  std::string server_version() const;

 private:
  explicit PgConnection(PGconn* c) : conn_(c) {}
  std::string error(const std::string& what) const;
  // The statement's results, waiting on the socket ourselves (libpq non-blocking) until
  // answer_timeout_s_: a server or network gone silent — one whose kernel still acknowledges,
  // a proxy that stopped forwarding — fails the statement instead of holding the thread.
  PgResultOr<PgResult> results(const std::string& what);
  std::optional<std::string> flush(const std::string& what);
  std::optional<std::string> wait_socket(short events, const std::string& what);
  // A statement (or a page of COPY rows) has answer_timeout_s_ from now.
  void arm_deadline();
  PGconn* conn_;
  double answer_timeout_s_ = 65;
  std::chrono::steady_clock::time_point deadline_;
  bool broken_ = false;
};

// One row of COPY's text format: fields tab-separated, NULL as \N, backslash, tab, newline and
// carriage return escaped; doubles with 17 significant digits, so each reads back exactly.
class CopyRow {
 public:
  CopyRow& text(const std::string& v);
  CopyRow& number(double v);
  CopyRow& integer(long v);
  CopyRow& boolean(bool v);
  CopyRow& null();
  void end(std::string& out);

 private:
  void sep();
  std::string row_;
  bool first_ = true;
};

}  // namespace magrig::fleet
