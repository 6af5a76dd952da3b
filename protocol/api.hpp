#pragma once
// The JSON socket API's framing and messages (docs/api.md): one JSON object per line, each with a
// `class`; the client's `id` is echoed; errors are {"class":"ERROR","id":…,"code":…,"message":…}
// with stable codes; unknown fields are ignored.
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>

namespace magrig::protocol {

inline constexpr int kProtoMajor = 2;  // 2: one encoding of an attitude (docs/api.md)
inline constexpr int kProtoMinor = 0;
inline constexpr const char* kRelease = "0.1.0";
// EXPORT with "raw": true: the readings a page holds at most (about 2 MB of CSV, far below a
// client's output limit; the columns are protocol/messages.hpp's).
inline constexpr long kMaxReadingsPerPage = 20000;

// Stable error codes for scripts.
namespace errc {
inline constexpr const char* bad_json = "bad_json";        // the line is not a JSON object
inline constexpr const char* bad_request = "bad_request";  // a field is missing or wrong
inline constexpr const char* unknown_command = "unknown_command";
inline constexpr const char* not_found = "not_found";          // no such job
inline constexpr const char* invalid_state = "invalid_state";  // e.g. confirm when nothing waits
inline constexpr const char* invalid_spec = "invalid_spec";    // a job spec that cannot run
inline constexpr const char* too_long = "too_long";            // request over the size limit
inline constexpr const char* device_error = "device_error";
inline constexpr const char* store_error = "store_error";
inline constexpr const char* fit_error = "fit_error";
inline constexpr const char* unplannable = "unplannable";  // PLAN: the reach cannot fix the model
inline constexpr const char* permission_denied = "permission_denied";
inline constexpr const char* rig_fault = "rig_fault";    // latched table faults: check, then RESET
inline constexpr const char* queue_full = "queue_full";  // limits.max_queued_jobs reached
inline constexpr const char* busy = "busy";  // the worker's queue is full: try again later
inline constexpr const char* too_many_clients = "too_many_clients";  // api.max_clients reached
inline constexpr const char* idle_timeout = "idle_timeout";  // no request for api.idle_timeout_ms
}  // namespace errc

struct Request {
  std::string cls;    // upper case: VERSION, STATUS, SUBMIT, ...
  nlohmann::json id;  // echoed; null when absent
  nlohmann::json body;
};

nlohmann::json hello();
nlohmann::json error(const nlohmann::json& id, std::string_view code, std::string_view message);
nlohmann::json reply(const Request& request, std::string_view cls,
                     nlohmann::json fields = nlohmann::json::object());

// A request line → Request, or the ERROR reply to send.
struct ParsedRequest {
  std::optional<Request> request;
  nlohmann::json error;  // set when request is empty
};
ParsedRequest parse_request(std::string_view line);

}  // namespace magrig::protocol
