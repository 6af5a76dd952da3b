// The API's request parser on any bytes a client may send as one line: it never throws or
// crashes, and whatever it refuses gets an ERROR with a stable code and a message.
#include <cstdint>
#include <cstdlib>
#include <set>
#include <string_view>

#include "protocol/api.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace magrig::protocol;
  const std::string_view line(reinterpret_cast<const char*>(data), size);
  const ParsedRequest p = parse_request(line);
  static const std::set<std::string> kCodes = {errc::bad_json, errc::bad_request,
                                               errc::unknown_command};
  if (p.request) {
    if (p.request->cls.empty() || !p.request->body.is_object()) std::abort();
    (void)reply(*p.request, "OK").dump();  // the reply echoes any id without throwing
  } else {
    if (p.error.value("class", "") != "ERROR") std::abort();
    if (!kCodes.count(p.error.value("code", ""))) std::abort();
    if (p.error.value("message", "").empty()) std::abort();
    (void)p.error.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  }
  return 0;
}
