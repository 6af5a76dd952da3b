#pragma once
// magrigctl's -o FILE: written to FILE.partial and renamed when complete, so a failed run leaves
// an earlier FILE as it was; without a path, the given stream.
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <optional>
#include <ostream>
#include <string>

namespace magrig::cli {

// Output to -o FILE goes to FILE.partial first and is renamed when complete: a failed run
// leaves an older FILE as it was.
class Output {
 public:
  Output(const std::string& path, std::ostream& fallback) : path_(path), out_(&fallback) {
    if (path_.empty()) return;
    file_.open(path_ + ".partial", std::ios::binary | std::ios::trunc);
    out_ = &file_;
  }
  ~Output() {
    if (!path_.empty() && !committed_) std::remove((path_ + ".partial").c_str());
  }
  std::optional<std::string> open_error() const {
    if (!path_.empty() && !file_.is_open())
      return path_ + ".partial: cannot create: " + std::strerror(errno);
    return std::nullopt;
  }
  std::ostream& stream() { return *out_; }
  std::optional<std::string> commit() {
    out_->flush();
    if (path_.empty())
      return out_->good() ? std::nullopt : std::optional<std::string>("write failed");
    file_.close();
    if (!file_) return path_ + ".partial: write failed";
    if (std::rename((path_ + ".partial").c_str(), path_.c_str()) != 0)
      return path_ + ": cannot rename into place: " + std::strerror(errno);
    committed_ = true;
    return std::nullopt;
  }

 private:
  std::string path_;
  std::ofstream file_;
  std::ostream* out_;
  bool committed_ = false;
};

}  // namespace magrig::cli
