#include "daemon/instance_lock.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <system_error>

namespace magrig::daemon {

namespace {
// The store as the file system knows it: through every symlink, `..` and doubled slash, so that
// no spelling of the path names another lock (a symlink to the store let a second magrigd in).
// As written where it cannot be resolved (a missing parent: the store's open then fails).
std::string resolved(const std::string& store_path) {
  std::error_code ec;
  const auto p = std::filesystem::weakly_canonical(store_path, ec);
  return ec || p.empty() ? store_path : p.string();
}
}  // namespace

Result<InstanceLock, std::string> InstanceLock::acquire(const std::string& written_path) {
  const std::string store_path = resolved(written_path);
  std::string path = store_path + ".lock";
  bool writable = true;
  int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC | O_NOFOLLOW, 0644);
  if (fd < 0 && (errno == EROFS || errno == EACCES)) {
    // A read-only store: lock the store itself (flock needs no write access).
    const int e = errno;
    writable = false;
    fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
    if (fd < 0) {
      path = store_path;
      fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    }
    if (fd < 0)
      return "cannot create the instance lock " + store_path + ".lock: " + std::strerror(e);
  }
  if (fd < 0) return "cannot open the instance lock " + path + ": " + std::strerror(errno);
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int e = errno;
    std::string holder;
    char buf[32] = {};
    if (::pread(fd, buf, sizeof buf - 1, 0) > 0) {
      holder = buf;
      while (!holder.empty() && (holder.back() == '\n' || holder.back() == ' ')) holder.pop_back();
    }
    ::close(fd);
    if (e == EWOULDBLOCK)
      return "another magrigd" + (holder.empty() ? std::string() : " (pid " + holder + ")") +
             " holds " + path + "; this one exits and changes nothing";
    return "cannot lock " + path + ": " + std::strerror(e);
  }
  if (writable) {  // for the message a second instance prints
    const std::string pid = std::to_string(::getpid()) + "\n";
    if (::ftruncate(fd, 0) != 0 || ::pwrite(fd, pid.data(), pid.size(), 0) < 0) {
      // The lock holds without the pid; only the message is poorer.
    }
  }
  return InstanceLock(fd, path);
}

InstanceLock::~InstanceLock() {
  if (fd_ >= 0) ::close(fd_);  // releases the lock
}

}  // namespace magrig::daemon
