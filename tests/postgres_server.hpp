#pragma once
// A real PostgreSQL for a test: Debian's postgresql-15, initdb into a fresh directory, the
// server on a Unix socket in that directory only (no TCP port, nothing shared with another
// test), passwords checked (scram-sha-256). As root, initdb and postgres refuse to run: they
// run as nobody (setpriv). Stopped and removed afterwards.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <glob.h>
#include <filesystem>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>

#include "daemon_process.hpp"
#include "fleet/pg.hpp"

namespace magrig::testing {

class PostgresServer {
 public:
  static constexpr const char* kSuperPassword = "super-secret-1";
  static constexpr const char* kRigPassword = "rig-password-1";
  static constexpr const char* kReaderPassword = "reader-password-1";

  // durable: fsync on, as a production server (benchmarks); off for tests, which only crash it.
  explicit PostgresServer(bool durable = false) : durable_(durable) {
    bin_ = find_bin();
    char tmpl[] = "/tmp/mgpg-XXXXXX";
    if (!::mkdtemp(tmpl)) throw std::runtime_error("mkdtemp failed");
    dir_ = tmpl;
    if (::geteuid() == 0) {
      if (::chown(dir_.c_str(), 65534, 65534) != 0) throw std::runtime_error("chown failed");
      as_ = "setpriv --reuid=65534 --regid=65534 --clear-groups -- ";
    }
    {
      std::ofstream(dir_ + "/pw") << kSuperPassword << "\n";
      if (::geteuid() == 0 && ::chown((dir_ + "/pw").c_str(), 65534, 65534) != 0)
        throw std::runtime_error("chown failed");
    }
    int rc = -1;
    const std::string out =
        run_command(as_ + bin_ + "/initdb -D " + dir_ + "/data -U postgres --pwfile=" + dir_ +
                        "/pw --auth=scram-sha-256 -E UTF8 --locale=C 2>&1",
                    &rc);
    if (rc != 0) throw std::runtime_error("initdb failed: " + out);
    start();
    sql("CREATE ROLE magrig LOGIN PASSWORD '" + std::string(kRigPassword) +
            "';"
            "CREATE ROLE fleet_reader LOGIN PASSWORD '" +
            kReaderPassword + "';",
        "postgres");
    sql("CREATE DATABASE fleet OWNER magrig", "postgres");  // never in a transaction
    // docs/fleet.md's read-only role: whatever magrig creates, the reader may read.
    sql("ALTER DEFAULT PRIVILEGES FOR ROLE magrig IN SCHEMA public "
        "GRANT SELECT ON TABLES TO fleet_reader;");
  }
  ~PostgresServer() {
    stop("immediate");
    std::filesystem::remove_all(dir_);
  }
  PostgresServer(const PostgresServer&) = delete;
  PostgresServer& operator=(const PostgresServer&) = delete;

  // The connection string for a user of the fleet database (no password: that is a file).
  std::string conninfo(const std::string& user = "magrig", const std::string& db = "fleet") const {
    return "host=" + dir_ + " port=" + std::to_string(tls_ ? tcp_port_ : 5432) + " dbname=" + db +
           " user=" + user;
  }
  const std::string& dir() const { return dir_; }

  // Restarts the server also listening on TCP (localhost, a free port) with TLS: a certificate
  // for "localhost" made here, self-signed (its own CA: tls_ca()). Returns the port.
  int enable_tls() {
    stop();
    int rc = -1;
    const std::string out =
        run_command(as_ +
                        "openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=localhost "
                        "-addext subjectAltName=DNS:localhost -keyout " +
                        dir_ + "/server.key -out " + dir_ + "/server.crt 2>&1",
                    &rc);
    if (rc != 0) throw std::runtime_error("openssl failed: " + out);
    tcp_port_ = free_tcp_port();
    tls_ = true;
    start();
    return tcp_port_;
  }
  std::string tls_ca() const { return dir_ + "/server.crt"; }
  // Over TCP to localhost with TLS, the server's certificate checked against `root_ca`.
  std::string tls_conninfo(const std::string& root_ca, const std::string& user = "magrig") const {
    return "host=localhost port=" + std::to_string(tcp_port_) + " dbname=fleet user=" + user +
           " sslmode=verify-full sslrootcert=" + root_ca;
  }

  void start() {
    int rc = -1;
    const std::string tcp = tls_
                                ? " -c listen_addresses=localhost -p " + std::to_string(tcp_port_) +
                                      " -c ssl=on -c ssl_cert_file=" + dir_ +
                                      "/server.crt -c ssl_key_file=" + dir_ + "/server.key"
                                : " -c listen_addresses='' -p 5432";
    const std::string out = run_command(as_ + bin_ + "/pg_ctl -D " + dir_ + "/data -l " + dir_ +
                                            "/log -w -t 60 -o \"-k " + dir_ + tcp +
                                            " -c fsync=" + (durable_ ? "on" : "off") +
                                            " -c dynamic_shared_memory_type=mmap\" start 2>&1",
                                        &rc);
    if (rc != 0) throw std::runtime_error("pg_ctl start failed: " + out + log());
    running_ = true;
  }
  // fast: the clients are told and disconnected; immediate: as a crash (no checkpoint).
  void stop(const char* mode = "fast") {
    if (!running_) return;
    run_command(as_ + bin_ + "/pg_ctl -D " + dir_ + "/data -m " + mode + " -w stop 2>&1");
    running_ = false;
  }
  std::string log() const { return read_text(dir_ + "/log"); }

  // A connection as the superuser, for the test's own checks and changes.
  std::unique_ptr<fleet::PgConnection> superuser(const std::string& db = "fleet") const {
    const std::string pw = dir_ + "/pw-client";
    {
      std::ofstream(pw) << kSuperPassword << "\n";
      ::chmod(pw.c_str(), 0600);
    }
    auto c = fleet::PgConnection::open({conninfo("postgres", db), pw, "test", false, 10, 60, {}});
    if (!c) throw std::runtime_error(c.error());
    return std::move(c.value());
  }
  void sql(const std::string& statements, const std::string& db = "fleet") const {
    auto c = superuser(db);
    if (auto r = c->exec(statements); !r) throw std::runtime_error(r.error());
  }
  // The first column of the first row, as text ("" when no row).
  std::string scalar(const std::string& query) const {
    auto c = superuser();
    auto r = c->exec(query);
    if (!r) throw std::runtime_error(r.error());
    return r.value().rows() ? r.value().text(0, 0) : "";
  }

 private:
  static std::string find_bin() {
    glob_t g{};
    std::string found;
    if (::glob("/usr/lib/postgresql/*/bin/initdb", 0, nullptr, &g) == 0 && g.gl_pathc)
      found = std::filesystem::path(g.gl_pathv[g.gl_pathc - 1]).parent_path();
    ::globfree(&g);
    if (found.empty()) throw std::runtime_error("no PostgreSQL server (apt install postgresql-15)");
    return found;
  }
  // A port no one listens on now (the kernel's choice); the server takes it a moment later.
  static int free_tcp_port() {
    const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t n = sizeof a;
    if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &n) != 0) {
      ::close(fd);
      throw std::runtime_error("no free TCP port");
    }
    ::close(fd);
    return ntohs(a.sin_port);
  }
  std::string bin_, dir_, as_;
  bool running_ = false, durable_ = false, tls_ = false;
  int tcp_port_ = 0;
};

// Waits (bounded, 60 s) until the query's first value is `want`, asking every 50 ms.
inline bool eventually_rows(const PostgresServer& pg, const std::string& query,
                            const std::string& want) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (std::chrono::steady_clock::now() < until) {
    try {
      if (pg.scalar(query) == want) return true;
    } catch (const std::runtime_error&) {  // not yet: the tables are made by the first rig
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(50));  // polling the server, bounded
  }
  return false;
}

// A password file as libpq's settings want it: the first line, mode 0600.
inline std::string write_password_file(const std::string& path, const std::string& password,
                                       mode_t mode = 0600) {
  std::ofstream(path) << password << "\n";
  ::chmod(path.c_str(), mode);
  return path;
}

}  // namespace magrig::testing
