#include "daemon/api_server.hpp"

#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include <array>
#include <deque>
#include <type_traits>

namespace magrig::daemon {

namespace asio = boost::asio;
using local = asio::local::stream_protocol;

class SessionBase : public std::enable_shared_from_this<SessionBase> {
 public:
  virtual ~SessionBase() = default;
  virtual void send(const nlohmann::json& message) = 0;
  virtual void send_line(std::string line) = 0;
  virtual void deferred_reply(std::string line) = 0;
  // A long line, parsed on the worker.
  virtual void parsed(std::shared_ptr<protocol::ParsedRequest> request) = 0;
  virtual void close() = 0;
  virtual bool watching() const = 0;
};

// One client, over a Unix or a TCP socket.
template <typename Protocol>
class ApiSession final : public SessionBase {
 public:
  using Socket = typename Protocol::socket;
  ApiSession(ApiServer& server, Socket socket, Listener kind)
      : server_(server), socket_(std::move(socket)) {
    info_.listener = kind;
    info_.gone = gone_;
    if constexpr (std::is_same_v<Protocol, local>)
      info_.peer = peer_credentials(socket_.native_handle());
  }

  void start() {
    info_.deferred_send = [weak = std::weak_ptr<SessionBase>(this->shared_from_this()),
                           ex = socket_.get_executor()](std::string line) {
      asio::post(ex, [weak, line = std::move(line)]() mutable {
        if (auto s = weak.lock()) s->deferred_reply(std::move(line));
      });
    };
    send(protocol::hello());
    arm_idle();
    read();
  }

  // A connection that sends nothing for api.idle_timeout_ms is closed, unless it watches.
  void arm_idle() {
    if (server_.idle_limit_.count() <= 0) return;
    idle_.expires_after(server_.idle_limit_);
    auto self = shared_from_this();
    idle_.async_wait([this, self](const boost::system::error_code& ec) {
      if (ec || closed_) return;
      if (info_.watching) return arm_idle();
      send(protocol::error(
          nullptr, protocol::errc::idle_timeout,
          "no request for " + std::to_string(server_.idle_limit_.count()) + " ms; closing"));
      closing_after_write_ = true;
    });
  }

  void send(const nlohmann::json& message) override { send_line(ApiServer::line(message)); }

  // The reply to a deferred request: sent, then the client's requests are read again.
  void deferred_reply(std::string line) override {
    if (closed_) return;
    send_line(std::move(line));
    awaiting_ = false;
    if (closed_) return;
    arm_idle();
    continue_reading();
  }

  void send_line(std::string line) override {
    if (closed_) return;
    if (queue_.size() >= server_.max_queued_ ||
        queued_bytes_ + line.size() > server_.max_queued_bytes_) {
      // A client that does not read is dropped, never waited for.
      spdlog::warn("API client (pid {}) dropped: {} messages, {} bytes queued unread",
                   info_.peer.pid, queue_.size(), queued_bytes_);
      close();
      return;
    }
    queued_bytes_ += line.size();
    queue_.push_back(std::move(line));
    if (queue_.size() == 1) write();
  }

  bool watching() const override { return info_.watching; }
  const ClientInfo& info() const { return info_; }

  // Not admitted: the ERROR, then close (a small line to a fresh socket does not block).
  void refuse(const nlohmann::json& error) {
    const std::string line = error.dump() + "\n";
    boost::system::error_code ignored;
    socket_.non_blocking(true, ignored);
    asio::write(socket_, asio::buffer(line), ignored);
    socket_.shutdown(Socket::shutdown_both, ignored);
    socket_.close(ignored);
    closed_ = true;
  }

  void close() override {
    if (closed_) return;
    closed_ = true;
    *gone_ = true;
    stall_.cancel();
    idle_.cancel();
    boost::system::error_code ignored;
    socket_.shutdown(Socket::shutdown_both, ignored);
    socket_.close(ignored);
    server_.sessions_.erase(shared_from_this());
  }

 private:
  void read() {
    auto self = shared_from_this();
    asio::async_read_until(
        socket_, asio::dynamic_buffer(in_, server_.max_request_bytes_), '\n',
        [this, self](boost::system::error_code ec, std::size_t n) {
          if (closed_) return;
          if (ec == asio::error::not_found) {
            // Over the limit without a newline: say so, then hang up.
            send(protocol::error(
                nullptr, protocol::errc::too_long,
                "request longer than " + std::to_string(server_.max_request_bytes_) + " bytes"));
            closing_after_write_ = true;
            return;
          }
          if (ec == asio::error::eof && !queue_.empty()) {
            // The client has finished sending (a half-close, as `echo … | socat` does): what
            // it asked for is still sent, then the connection closes.
            read_closed_ = true;
            return;
          }
          if (ec) return close();
          std::string line = in_.substr(0, n - 1);
          in_.erase(0, n);
          if (!line.empty() && line.back() == '\r') line.pop_back();
          if (!line.empty()) {
            arm_idle();
            handle(std::move(line));
          }
          if (closed_ || awaiting_) return;  // a deferred reply reads on when it is sent
          continue_reading();
        });
  }

  void continue_reading() {
    // Back-pressure: a client that sends faster than it reads is not read from until its
    // replies drain, so its requests cannot pile up replies without bound. One that stays
    // stalled is dropped.
    if (queued_bytes_ > kPauseBytes || queue_.size() > server_.max_queued_ / 2) return pause();
    if (!read_closed_) read();
  }

  void handle(std::string line) {
    if (line.size() > kParseOnWorkerBytes) return parse_on_worker(std::move(line));
    auto request = protocol::parse_request(line);
    dispatch(request);
  }

  // A long line is parsed on the server's parse worker: a 16 MiB request (api.max_request_bytes
  // allows it) took 2 s on the io loop, which the table's watchdog feed waits for. The client's
  // next request is read once this one has been handled, as for a deferred reply.
  void parse_on_worker(std::string line) {
    std::weak_ptr<SessionBase> weak = this->shared_from_this();
    auto text = std::make_shared<std::string>(std::move(line));
    std::weak_ptr<Worker> worker = server_.parse_worker_;
    const bool posted =
        server_.parse_worker_->try_post([weak, worker, text, ex = socket_.get_executor()] {
          auto request = std::make_shared<protocol::ParsedRequest>(protocol::parse_request(*text));
          std::string().swap(*text);  // the copy of the line goes now, not with the last owner
          asio::post(ex, [weak, worker, request]() mutable {
            if (auto s = weak.lock()) return s->parsed(std::move(request));
            // The client has gone: freed on the worker all the same (unless it has stopped).
            if (auto w = worker.lock())
              w->post([request = std::move(request)]() mutable { request.reset(); });
          });
        });
    if (!posted)
      return send(protocol::error(nullptr, protocol::errc::busy,
                                  "requests over " + std::to_string(kParseOnWorkerBytes >> 10) +
                                      " KiB: " + std::to_string(ApiServer::kParseQueue) +
                                      " of other clients are being read; try again shortly"));
    awaiting_ = true;
  }

  void parsed(std::shared_ptr<protocol::ParsedRequest> request) override {
    if (!closed_) {
      awaiting_ = false;
      dispatch(*request);
    }
    // What the handler left of it is freed on the worker too: 8 million values took a second.
    server_.parse_worker_->post([request = std::move(request)]() mutable { request.reset(); });
    if (closed_ || awaiting_) return;
    arm_idle();
    continue_reading();
  }

  void dispatch(protocol::ParsedRequest& parsed) {
    if (!parsed.request) return send(parsed.error);
    nlohmann::json reply;
    info_.deferred = false;
    try {
      reply = server_.handler_(*parsed.request, info_);
      awaiting_ = info_.deferred;
    } catch (const std::exception& e) {  // a handler bug must not take the daemon down
      reply = protocol::error(parsed.request->id, protocol::errc::bad_request,
                              std::string("internal error: ") + e.what());
    }
    if (!reply.is_null()) send(reply);
    for (auto& m : info_.follow_ups) send(m);
    info_.follow_ups.clear();
  }

  void pause() {
    paused_ = true;
    arm_stall();
  }
  void arm_stall() {
    stall_.expires_after(server_.stall_limit_);
    auto self = shared_from_this();
    stall_.async_wait([this, self](const boost::system::error_code& ec) {
      if (ec || closed_ || !paused_) return;
      spdlog::warn("API client (pid {}) dropped: read nothing of {} bytes for {} ms",
                   info_.peer.pid, queued_bytes_, server_.stall_limit_.count());
      close();
    });
  }

  // After an ERROR that ends the connection: stop sending, then read and discard what the client
  // still sends until it closes (bounded), so that closing does not reset the connection and lose
  // the ERROR on its way (a lingering close).
  void linger() {
    boost::system::error_code ignored;
    socket_.shutdown(Socket::shutdown_send, ignored);
    auto self = shared_from_this();
    socket_.async_read_some(asio::buffer(scratch_),
                            [this, self](boost::system::error_code ec, std::size_t n) {
                              if (closed_) return;
                              discarded_ += n;
                              if (ec || discarded_ > kMaxLingerBytes) return close();
                              linger();
                            });
  }

  void write() {
    auto self = shared_from_this();
    asio::async_write(socket_, asio::buffer(queue_.front()),
                      [this, self](boost::system::error_code ec, std::size_t) {
                        if (closed_) return;
                        if (ec) return close();
                        queued_bytes_ -= queue_.front().size();
                        queue_.pop_front();
                        if (paused_ && queued_bytes_ <= kPauseBytes / 2 &&
                            queue_.size() <= server_.max_queued_ / 4) {
                          paused_ = false;
                          stall_.cancel();
                          if (!read_closed_ && !awaiting_) read();
                        } else if (paused_) {
                          arm_stall();  // progress: the client reads
                        }
                        if (!queue_.empty())
                          write();
                        else if (closing_after_write_)
                          linger();
                        else if (read_closed_ && !awaiting_)
                          close();
                      });
  }

  ApiServer& server_;
  Socket socket_;
  std::string in_;
  std::deque<std::string> queue_;
  ClientInfo info_;
  bool closed_ = false, closing_after_write_ = false, read_closed_ = false, paused_ = false;
  bool awaiting_ = false;  // a deferred reply is being computed
  std::shared_ptr<std::atomic<bool>> gone_ = std::make_shared<std::atomic<bool>>(false);
  std::size_t queued_bytes_ = 0;
  asio::steady_timer stall_{socket_.get_executor()}, idle_{socket_.get_executor()};
  static constexpr std::size_t kPauseBytes = 1 << 20;  // stop reading the client's requests
  // Lines longer than the default api.max_request_bytes are parsed off the io loop.
  static constexpr std::size_t kParseOnWorkerBytes = 64 << 10;
  static constexpr std::size_t kMaxLingerBytes = 16 << 20;
  std::array<char, 8192> scratch_{};
  std::size_t discarded_ = 0;
};

ApiServer::ApiServer(asio::io_context& io, std::size_t max_request_bytes, std::size_t max_queued,
                     std::size_t max_queued_bytes, std::chrono::milliseconds stall_limit,
                     std::size_t max_clients, std::chrono::milliseconds idle_limit, Handler handler)
    : io_(io),
      max_request_bytes_(max_request_bytes),
      max_queued_(max_queued),
      max_queued_bytes_(max_queued_bytes),
      stall_limit_(stall_limit),
      max_clients_(max_clients),
      idle_limit_(idle_limit),
      handler_(std::move(handler)) {}

ApiServer::~ApiServer() {
  close();
}

Result<std::monostate, std::string> ApiServer::listen_unix(const std::string& path, Listener kind,
                                                           unsigned mode, long gid) {
  if (path.size() >= sizeof(sockaddr_un::sun_path))
    return path + ": longer than the " + std::to_string(sizeof(sockaddr_un::sun_path) - 1) +
           " bytes a Unix socket path may have";
  struct stat st {};
  if (::lstat(path.c_str(), &st) == 0) {
    // Only a socket (a stale one of a previous run) is replaced; never a file that is not ours.
    if (!S_ISSOCK(st.st_mode)) return path + ": exists and is not a socket; refusing to replace it";
    // A socket someone still listens on is theirs (another magrigd with its own store but this
    // api.unix_socket took it, and stranded the first): only a refused connection says stale.
    local::socket probe(io_);
    boost::system::error_code probe_ec;
    probe.open(local(), probe_ec);
    if (!probe_ec) probe.non_blocking(true, probe_ec);
    if (!probe_ec) probe.connect(local::endpoint(path), probe_ec);
    if (probe_ec != asio::error::connection_refused)
      return path + ": in use (" +
             (probe_ec ? probe_ec.message() : std::string("a connection was accepted")) +
             "): another process listens on it, perhaps a magrigd with this api.unix_socket; "
             "refusing to replace it";
    ::unlink(path.c_str());
  }
  boost::system::error_code ec;
  auto acceptor = std::make_unique<local::acceptor>(io_);
  acceptor->open(local(), ec);
  if (!ec) {
    // Created with its mode from the start (no window between bind and chmod), then given the
    // control group before anyone may connect.
    const mode_t old = ::umask(static_cast<mode_t>(~mode & 0777));
    acceptor->bind(local::endpoint(path), ec);
    ::umask(old);
  }
  if (!ec && gid >= 0 &&
      ::chown(path.c_str(), static_cast<uid_t>(-1), static_cast<gid_t>(gid)) != 0)
    return path + ": cannot give it group " + std::to_string(gid) + ": " + std::strerror(errno);
  if (!ec) acceptor->listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return path + ": " + ec.message();
  if (::chmod(path.c_str(), mode) != 0) return path + ": cannot set mode: " + std::strerror(errno);
  serve_unix(std::move(acceptor), kind, path);
  return std::monostate{};
}

Result<std::monostate, std::string> ApiServer::adopt_unix(int fd, Listener kind) {
  boost::system::error_code ec;
  auto acceptor = std::make_unique<local::acceptor>(io_);
  acceptor->assign(local(), fd, ec);
  if (ec) return "activated socket (fd " + std::to_string(fd) + "): " + ec.message();
  serve_unix(std::move(acceptor), kind, "");
  return std::monostate{};
}

void ApiServer::serve_unix(std::unique_ptr<local::acceptor> acceptor, Listener kind,
                           std::string path) {
  unix_.push_back(std::make_unique<UnixListener>(
      UnixListener{std::move(acceptor), kind, std::move(path), asio::steady_timer(io_)}));
  accept(*unix_.back());
}

// Out of descriptors (EMFILE, ENFILE) or memory: accepting again at once would spin, so the
// accept waits on a timer, doubling to 1 s, and the condition is logged once until it clears.
bool ApiServer::accept_failed(const boost::system::error_code& ec, asio::steady_timer& timer,
                              std::function<void()> again) {
  if (ec == asio::error::operation_aborted) return false;
  const int e = ec.value();
  if (e == EMFILE || e == ENFILE || e == ENOBUFS || e == ENOMEM) {
    if (!accept_starved_)
      spdlog::error("API: cannot accept a client ({}); {} clients connected; retrying",
                    ec.message(), sessions_.size());
    accept_starved_ = true;
    accept_backoff_ = std::min(accept_backoff_ * 2, std::chrono::milliseconds(1000));
    // The listener's own timer, made beforehand: nothing is created while descriptors are
    // exhausted (one retry pending per listener).
    timer.expires_after(accept_backoff_);
    timer.async_wait([again](const boost::system::error_code& t) {
      if (!t) again();
    });
    return true;
  }
  again();  // a client that went away before we took it, and the like
  return true;
}

// Admits an accepted client, or tells it there are too many and hangs up. Peers with control
// rights on the control socket have a reserve beyond the cap, so the rig can still be stopped
// and driven while read-only clients fill it.
template <typename Session, typename Socket>
void ApiServer::admit(Socket socket, Listener kind) {
  if (accept_starved_) {
    spdlog::info("API: accepting clients again");
    accept_starved_ = false;
  }
  accept_backoff_ = std::chrono::milliseconds(50);
  auto s = std::make_shared<Session>(*this, std::move(socket), kind);
  const bool reserve = kind == Listener::control_unix && may_control_ && may_control_(s->info());
  if (sessions_.size() >= max_clients_ + (reserve ? kControlReserve : 0)) {
    s->refuse(protocol::error(nullptr, protocol::errc::too_many_clients,
                              std::to_string(sessions_.size()) +
                                  " clients are connected (api.max_clients " +
                                  std::to_string(max_clients_) + "); try again later"));
    if (!refusing_)
      spdlog::warn("API: refusing clients: {} connected (api.max_clients {})", sessions_.size(),
                   max_clients_);
    refusing_ = true;
    return;
  }
  refusing_ = false;
  sessions_.insert(s);
  s->start();
}

void ApiServer::accept(UnixListener& l) {
  l.acceptor->async_accept([this, &l](boost::system::error_code ec, local::socket socket) {
    if (ec) {
      if (l.acceptor->is_open()) accept_failed(ec, l.retry, [this, &l] { accept(l); });
      return;
    }
    admit<ApiSession<local>>(std::move(socket), l.kind);
    accept(l);
  });
}

Result<int, std::string> ApiServer::listen_tcp(const std::string& address, int port) {
  boost::system::error_code ec;
  const auto a = asio::ip::make_address(address, ec);
  if (ec) return "api.tcp.address " + address + ": " + ec.message();
  tcp_acceptor_ = std::make_unique<asio::ip::tcp::acceptor>(io_);
  const asio::ip::tcp::endpoint ep(a, static_cast<unsigned short>(port));
  tcp_acceptor_->open(ep.protocol(), ec);
  if (!ec) tcp_acceptor_->set_option(asio::socket_base::reuse_address(true), ec);
  if (!ec) tcp_acceptor_->bind(ep, ec);
  if (!ec) tcp_acceptor_->listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return "api.tcp " + address + ":" + std::to_string(port) + ": " + ec.message();
  accept_tcp();
  return static_cast<int>(tcp_acceptor_->local_endpoint().port());
}

void ApiServer::accept_tcp() {
  tcp_acceptor_->async_accept([this](boost::system::error_code ec, asio::ip::tcp::socket socket) {
    if (ec) {
      if (tcp_acceptor_->is_open()) accept_failed(ec, tcp_retry_, [this] { accept_tcp(); });
      return;
    }
    admit<ApiSession<asio::ip::tcp>>(std::move(socket), Listener::tcp);
    accept_tcp();
  });
}

std::string ApiServer::line(const nlohmann::json& message) {
  // replace: a string that is not UTF-8 must not throw out of the io loop.
  return message.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
}

void ApiServer::broadcast(const nlohmann::json& event) {
  const auto copy = sessions_;  // send() may drop a session
  const std::string text = line(event);
  for (const auto& s : copy)
    if (s->watching()) s->send_line(text);
}

void ApiServer::close() {
  boost::system::error_code ignored;
  tcp_retry_.cancel();
  for (auto& l : unix_) {
    l->retry.cancel();
    l->acceptor->close(ignored);
    if (!l->path.empty()) ::unlink(l->path.c_str());
    l->path.clear();
  }
  if (tcp_acceptor_) tcp_acceptor_->close(ignored);
  const auto copy = sessions_;
  for (const auto& s : copy) s->close();
}

}  // namespace magrig::daemon
