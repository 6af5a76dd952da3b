#include "daemon/access.hpp"

#include <grp.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <array>

namespace magrig::daemon {

PeerCredentials peer_credentials(int fd) {
  PeerCredentials p;
  ucred cred{};
  socklen_t len = sizeof cred;
  if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) == 0) {
    p.uid = cred.uid;
    p.gid = cred.gid;
    p.pid = cred.pid;
  }
  // The peer's supplementary groups as the kernel holds them (Linux ≥ 4.13): not the group
  // database, which may differ from what the process really has.
  std::array<gid_t, 256> groups{};
  len = sizeof groups;
  if (::getsockopt(fd, SOL_SOCKET, SO_PEERGROUPS, groups.data(), &len) == 0)
    for (socklen_t i = 0; i < len / sizeof(gid_t); ++i) p.groups.push_back(groups[i]);
  return p;
}

Result<AccessPolicy, std::string> make_access_policy(const std::string& control_group,
                                                     std::string tcp_token) {
  AccessPolicy a;
  a.tcp_token = std::move(tcp_token);
  if (control_group.empty()) {
    a.control_gid = ::getegid();
  } else {
    std::array<char, 16384> buf{};
    group g{}, *found = nullptr;
    if (::getgrnam_r(control_group.c_str(), &g, buf.data(), buf.size(), &found) != 0 || !found)
      return "api.control_group: no group named \"" + control_group + "\"";
    a.control_gid = found->gr_gid;
  }
  std::array<char, 16384> buf{};
  group g{}, *found = nullptr;
  a.group_name =
      ::getgrgid_r(static_cast<gid_t>(a.control_gid), &g, buf.data(), buf.size(), &found) == 0 &&
              found
          ? found->gr_name
          : "gid " + std::to_string(a.control_gid);
  return a;
}

bool constant_time_equal(std::string_view a, std::string_view b) {
  const std::size_t n = std::max(a.size(), b.size());
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  for (std::size_t i = 0; i < n; ++i) {
    const auto x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const auto y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= static_cast<unsigned char>(x ^ y);
  }
  // Through a volatile so the compiler cannot turn the loop into an early-exit compare.
  volatile unsigned char result = diff;
  return result == 0;
}

std::optional<std::string> control_refusal(const AccessPolicy& policy, Listener listener,
                                           const PeerCredentials& peer, std::string_view cls,
                                           bool control, const std::string* token) {
  if (!control) return std::nullopt;
  const std::string what = std::string(cls) + " is a control command";
  switch (listener) {
    case Listener::read_only_unix:
      return what + "; this socket is read-only (api.read_only_socket): use the control socket";
    case Listener::tcp:
      if (policy.tcp_token.empty())
        return what +
               "; the TCP listener is read-only (no api.tcp.token_file): use the Unix socket";
      if (!token) return what + "; over TCP it needs \"token\" (from api.tcp.token_file)";
      if (!constant_time_equal(*token, policy.tcp_token)) return what + "; the token is wrong";
      return std::nullopt;
    case Listener::control_unix: {
      const bool same_user = peer.uid >= 0 && peer.uid == static_cast<long>(::geteuid());
      const bool in_group = peer.gid == policy.control_gid ||
                            std::find(peer.groups.begin(), peer.groups.end(), policy.control_gid) !=
                                peer.groups.end();
      if (peer.uid == 0 || same_user || in_group) return std::nullopt;
      return what + "; uid " + std::to_string(peer.uid) + " (pid " + std::to_string(peer.pid) +
             ") is not in group " + policy.group_name + ", which may control the rig";
    }
  }
  return what;
}

}  // namespace magrig::daemon
