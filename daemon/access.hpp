#pragma once
// Who may control the rig. Read-only commands are open to anyone who reaches a socket; control
// commands (they move the table or change a job) need, on the control Unix socket, a peer in the
// service's group — checked on the kernel's credentials (SO_PEERCRED, SO_PEERGROUPS), not only on
// the socket file's mode — and, over TCP, the token from api.tcp.token_file. docs/api.md.
#include <sys/types.h>

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "calib/result.hpp"

namespace magrig::daemon {

enum class Listener { control_unix, read_only_unix, tcp };

struct PeerCredentials {
  long uid = -1, gid = -1, pid = -1;
  std::vector<long> groups;  // supplementary groups
};

// The kernel's record of the process at the other end of a Unix socket.
PeerCredentials peer_credentials(int fd);

struct AccessPolicy {
  long control_gid = -1;   // members may control over the control socket
  std::string group_name;  // for messages
  std::string tcp_token;   // empty: TCP is read-only
};

// api.control_group (empty: the daemon's own group) → the policy's group.
Result<AccessPolicy, std::string> make_access_policy(const std::string& control_group,
                                                     std::string tcp_token);

// Equal without an early exit, so the time taken does not tell how much of a guess was right.
bool constant_time_equal(std::string_view a, std::string_view b);

// Why this client may not send command `cls` (nullopt: it may): only a `control` command is
// ever refused. `token` is the request's.
std::optional<std::string> control_refusal(const AccessPolicy& policy, Listener listener,
                                           const PeerCredentials& peer, std::string_view cls,
                                           bool control, const std::string* token);

}  // namespace magrig::daemon
