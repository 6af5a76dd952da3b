#pragma once
// The API's transport: newline-delimited JSON over a Unix socket (Boost.Asio, one io thread).
// Each client gets HELLO on connect; requests over the size limit get ERROR too_long and the
// connection is closed; a client whose output queue fills (it does not read) is dropped, never
// the daemon blocked. Handlers run on the io thread and must not touch devices.
#include <array>
#include <atomic>
#include <boost/asio.hpp>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <vector>

#include "calib/result.hpp"
#include "daemon/access.hpp"
#include "daemon/worker.hpp"
#include "protocol/api.hpp"

namespace magrig::daemon {

class SessionBase;

struct ClientInfo {
  bool watching = false;
  Listener listener = Listener::control_unix;  // which socket it came in on
  PeerCredentials peer;                        // Unix sockets: from the kernel
  std::vector<nlohmann::json> follow_ups;      // sent right after the handler's reply
  // A reply that comes later: the handler sets `deferred` and returns null, and whoever computes
  // the reply calls deferred_send with it serialised (ApiServer::line) — from any thread; it does
  // nothing once the client has gone. The client's next request is not read until then, so
  // its replies stay in order and one client has one computation at a time.
  bool deferred = false;
  std::function<void(std::string line)> deferred_send;
  // Set when the client has gone (any thread may read it): work for it need not be done.
  std::shared_ptr<const std::atomic<bool>> gone;
};

class ApiServer {
 public:
  // The handler gets the request and the client; it returns the reply (or null for none).
  // The handler may move the request's body away (into work done elsewhere, where it is freed).
  using Handler = std::function<nlohmann::json(protocol::Request&, ClientInfo&)>;
  // A client is dropped when its unread output reaches max_queued messages or max_queued_bytes;
  // one whose replies pile up (half of either) is not read from until they drain, and is
  // dropped if it reads nothing for stall_limit.
  // At most max_clients at once (beyond: ERROR too_many_clients, closed; control peers on the
  // control socket have a small reserve); a client that sends nothing for idle_limit is closed
  // unless it watches (0: never).
  ApiServer(boost::asio::io_context& io, std::size_t max_request_bytes, std::size_t max_queued,
            std::size_t max_queued_bytes, std::chrono::milliseconds stall_limit,
            std::size_t max_clients, std::chrono::milliseconds idle_limit, Handler handler);
  ~ApiServer();

  // mode: 0660 for the control socket (the group's), 0666 for a read-only one; gid: the group
  // the socket file gets (-1: the daemon's). An existing file that is not a socket is an error.
  Result<std::monostate, std::string> listen_unix(const std::string& path, Listener kind,
                                                  unsigned mode, long gid = -1);
  // A listening Unix socket passed by systemd (socket activation); it is not unlinked on close.
  Result<std::monostate, std::string> adopt_unix(int fd, Listener kind);
  // Optional; off by default, and meant for the loopback. Returns the bound port.
  Result<int, std::string> listen_tcp(const std::string& address, int port);
  void broadcast(const nlohmann::json& event);  // to watching clients; io thread only
  // A message as it goes on the wire, one line (any thread: a big reply is serialised off the
  // io thread).
  static std::string line(const nlohmann::json& message);
  // Who gets the control reserve beyond api.max_clients (the access policy's check).
  void set_control_check(std::function<bool(const ClientInfo&)> may_control) {
    may_control_ = std::move(may_control);
  }
  std::size_t clients() const { return sessions_.size(); }
  void close();

 private:
  template <typename Protocol>
  friend class ApiSession;
  struct UnixListener {
    std::unique_ptr<boost::asio::local::stream_protocol::acceptor> acceptor;
    Listener kind;
    std::string path;                 // unlinked on close; empty when systemd owns it
    boost::asio::steady_timer retry;  // accept again after EMFILE
  };
  void serve_unix(std::unique_ptr<boost::asio::local::stream_protocol::acceptor> acceptor,
                  Listener kind, std::string path);
  void accept(UnixListener& l);
  void accept_tcp();
  bool accept_failed(const boost::system::error_code& ec, boost::asio::steady_timer& timer,
                     std::function<void()> again);
  template <typename Session, typename Socket>
  void admit(Socket socket, Listener kind);
  static constexpr std::size_t kControlReserve = 16;
  boost::asio::io_context& io_;
  std::size_t max_request_bytes_, max_queued_, max_queued_bytes_;
  std::chrono::milliseconds stall_limit_;
  std::size_t max_clients_;
  std::chrono::milliseconds idle_limit_;
  std::function<bool(const ClientInfo&)> may_control_;
  bool accept_starved_ = false, refusing_ = false;
  std::chrono::milliseconds accept_backoff_{50};
  boost::asio::steady_timer tcp_retry_{io_};  // the TCP listener's accept retry
  Handler handler_;
  std::vector<std::unique_ptr<UnixListener>> unix_;
  std::unique_ptr<boost::asio::ip::tcp::acceptor> tcp_acceptor_;
  std::set<std::shared_ptr<SessionBase>> sessions_;
  // Parses long requests off the io loop (at most kParseQueue waiting or being parsed). Last, so
  // it is stopped first: a parse that ends posts to sessions that are still there.
  static constexpr std::size_t kParseQueue = 4;
  std::shared_ptr<Worker> parse_worker_ = std::make_shared<Worker>(kParseQueue);
};

}  // namespace magrig::daemon
