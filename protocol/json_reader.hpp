#pragma once
// Reading configuration objects with errors that name the key and the rule:
//   turntable.axes[1].max_deg: must be ≤ 90, got 120
// Every known key is read through a Reader; keys nobody read are reported as unknown (a typo in
// a configuration must not pass silently).
#include <chrono>
#include <nlohmann/json.hpp>

#include <optional>
#include <set>
#include <string>
#include <vector>
#include "calib/result.hpp"

namespace magrig::protocol {

class Reader {
 public:
  Reader(const nlohmann::json& object, std::string path) : j_(object), path_(std::move(path)) {
    if (!j_.is_object()) fail("", "must be an object");
  }

  const std::string& path() const { return path_; }
  bool has(const std::string& key) const { return j_.is_object() && j_.contains(key); }
  void known(const std::string& key) { seen_.insert(key); }  // read by other means
  // The value at `key` for a reading of its own (nullptr when absent); counts as read.
  const nlohmann::json* value(const std::string& key) {
    if (!has(key)) return nullptr;
    seen_.insert(key);
    return &j_.at(key);
  }
  std::optional<std::string> error() const { return error_; }

  void number(const std::string& key, double& out, double min, double max);
  void integer(const std::string& key, int& out, long min, long max);
  void boolean(const std::string& key, bool& out);
  void text(const std::string& key, std::string& out);
  void choice(const std::string& key, std::string& out, const std::vector<std::string>& allowed);
  void millis(const std::string& key, std::chrono::milliseconds& out, long min, long max);
  // A nested object (nullopt when absent) and an array of objects.
  std::optional<Reader> object(const std::string& key);
  std::vector<Reader> objects(const std::string& key, size_t exact_count);
  // The first error, else a key present but never asked for; call after reading everything.
  std::optional<std::string> finish() const;
  void fail(const std::string& key, const std::string& rule);

 private:
  std::string where(const std::string& key) const {
    return key.empty() ? path_ : path_ + "." + key;
  }
  const nlohmann::json& j_;
  std::string path_;
  std::set<std::string> seen_;
  std::optional<std::string> error_;
};

// Reads a file that configures magrigd (the configuration, a schedule, a token): only a regular
// file — a FIFO, a device or a directory is refused with a message, never opened to block — of at
// most max_bytes. Errors start with the path.
struct FileText {
  std::string text;
};
Result<FileText, std::string> read_regular_file(const std::string& path,
                                                std::size_t max_bytes = 16u << 20);
// read_regular_file, then JSON no deeper than protocol::kMaxJsonDepth; errors name the path and,
// for bad JSON, where.
Result<nlohmann::json, std::string> read_json_file(const std::string& path);

}  // namespace magrig::protocol
