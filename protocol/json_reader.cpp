#include "protocol/json_reader.hpp"

#include "protocol/json_limits.hpp"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <sstream>

namespace magrig::protocol {
namespace {
std::string shown(const nlohmann::json& v) {
  std::string s = v.dump();
  return s.size() > 40 ? s.substr(0, 37) + "..." : s;
}
std::string num(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}
}  // namespace

void Reader::fail(const std::string& key, const std::string& rule) {
  if (!error_) error_ = where(key) + ": " + rule;
}

void Reader::number(const std::string& key, double& out, double min, double max) {
  seen_.insert(key);
  if (!j_.is_object() || !j_.contains(key)) return;
  const auto& v = j_[key];
  if (!v.is_number()) return fail(key, "must be a number, got " + shown(v));
  const double d = v.get<double>();
  if (!std::isfinite(d) || d < min) return fail(key, "must be ≥ " + num(min) + ", got " + shown(v));
  if (d > max) return fail(key, "must be ≤ " + num(max) + ", got " + shown(v));
  out = d;
}

void Reader::integer(const std::string& key, int& out, long min, long max) {
  seen_.insert(key);
  if (!j_.is_object() || !j_.contains(key)) return;
  const auto& v = j_[key];
  if (!v.is_number_integer()) return fail(key, "must be a whole number, got " + shown(v));
  const long i = v.get<long>();
  if (i < min) return fail(key, "must be ≥ " + std::to_string(min) + ", got " + shown(v));
  if (i > max) return fail(key, "must be ≤ " + std::to_string(max) + ", got " + shown(v));
  out = static_cast<int>(i);
}

void Reader::boolean(const std::string& key, bool& out) {
  seen_.insert(key);
  if (!j_.is_object() || !j_.contains(key)) return;
  if (!j_[key].is_boolean()) return fail(key, "must be true or false, got " + shown(j_[key]));
  out = j_[key].get<bool>();
}

void Reader::text(const std::string& key, std::string& out) {
  seen_.insert(key);
  if (!j_.is_object() || !j_.contains(key)) return;
  if (!j_[key].is_string()) return fail(key, "must be a string, got " + shown(j_[key]));
  out = j_[key].get<std::string>();
}

void Reader::choice(const std::string& key, std::string& out,
                    const std::vector<std::string>& allowed) {
  std::string v = out;
  text(key, v);
  for (const auto& a : allowed)
    if (a == v) {
      out = v;
      return;
    }
  std::string list;
  for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + a;
  fail(key, "must be one of " + list + ", got \"" + v + "\"");
}

void Reader::millis(const std::string& key, std::chrono::milliseconds& out, long min, long max) {
  int v = static_cast<int>(out.count());
  integer(key, v, min, max);
  out = std::chrono::milliseconds(v);
}

std::optional<Reader> Reader::object(const std::string& key) {
  seen_.insert(key);
  if (!j_.is_object() || !j_.contains(key)) return std::nullopt;
  if (!j_[key].is_object()) {
    fail(key, "must be an object, got " + shown(j_[key]));
    return std::nullopt;
  }
  return Reader(j_[key], where(key));
}

std::vector<Reader> Reader::objects(const std::string& key, size_t exact_count) {
  seen_.insert(key);
  std::vector<Reader> out;
  if (!j_.is_object() || !j_.contains(key)) return out;
  const auto& a = j_[key];
  if (!a.is_array() || a.size() != exact_count) {
    fail(key, "must be an array of " + std::to_string(exact_count) + " objects, got " + shown(a));
    return out;
  }
  for (size_t i = 0; i < a.size(); ++i) {
    if (!a[i].is_object()) {
      fail(key + "[" + std::to_string(i) + "]", "must be an object, got " + shown(a[i]));
      return {};
    }
    out.emplace_back(a[i], where(key) + "[" + std::to_string(i) + "]");
  }
  return out;
}

std::optional<std::string> Reader::finish() const {
  if (error_) return error_;
  if (j_.is_object())
    for (auto it = j_.begin(); it != j_.end(); ++it)
      if (!seen_.count(it.key())) return where(it.key()) + ": unknown key";
  return std::nullopt;
}

Result<FileText, std::string> read_regular_file(const std::string& path, std::size_t max_bytes) {
  // Non-blocking: opening a FIFO for reading would otherwise wait for a writer forever.
  const int fd = ::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY);
  if (fd < 0) return path + ": cannot open: " + std::strerror(errno);
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    const bool dir = S_ISDIR(st.st_mode);
    ::close(fd);
    return path + (dir ? ": is a directory, not a file"
                       : ": not a regular file (a FIFO, socket or device?)");
  }
  if (static_cast<std::size_t>(st.st_size) > max_bytes) {
    ::close(fd);
    return path + ": larger than " + std::to_string(max_bytes) + " bytes";
  }
  std::string out(static_cast<std::size_t>(st.st_size), '\0');
  std::size_t got = 0;
  while (got < out.size()) {
    const ssize_t n = ::read(fd, out.data() + got, out.size() - got);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    got += static_cast<std::size_t>(n);
  }
  ::close(fd);
  out.resize(got);
  return FileText{std::move(out)};
}

Result<nlohmann::json, std::string> read_json_file(const std::string& path) {
  auto text = read_regular_file(path);
  if (!text) return text.error();
  if (auto deep = protocol::json_too_deep(text->text)) return path + ": " + *deep;
  try {
    return nlohmann::json::parse(text->text);
  } catch (const nlohmann::json::parse_error& e) {
    return path + ": not valid JSON: " + e.what();
  }
}

}  // namespace magrig::protocol
