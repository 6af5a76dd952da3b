#pragma once
// One magrigd per store (and so per socket and rig): an exclusive flock(2) on a lock file beside
// the store, taken before anything else is touched. The kernel releases it when the process
// ends, however it ends, so a crash never leaves a stale lock.
#include <string>

#include "calib/result.hpp"

namespace magrig::daemon {

class InstanceLock {
 public:
  // Takes the lock for the store at store_path (the lock file is the store's resolved path, every
  // symlink followed, + ".lock"; where
  // that cannot be created, as on a read-only store, the store file itself is locked). The
  // error names the lock and, when another magrigd holds it, that one's pid.
  static Result<InstanceLock, std::string> acquire(const std::string& store_path);
  InstanceLock(InstanceLock&& other) noexcept : fd_(other.fd_), path_(std::move(other.path_)) {
    other.fd_ = -1;
  }
  InstanceLock& operator=(InstanceLock&&) = delete;
  InstanceLock(const InstanceLock&) = delete;
  ~InstanceLock();
  const std::string& path() const { return path_; }

 private:
  InstanceLock(int fd, std::string path) : fd_(fd), path_(std::move(path)) {}
  int fd_ = -1;
  std::string path_;
};

}  // namespace magrig::daemon
