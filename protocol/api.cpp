#include "protocol/api.hpp"

#include "protocol/json_limits.hpp"

#include <algorithm>
#include <cctype>

namespace magrig::protocol {

nlohmann::json hello() {
  return {{"class", "HELLO"},
          {"release", kRelease},
          {"proto_major", kProtoMajor},
          {"proto_minor", kProtoMinor}};
}

nlohmann::json error(const nlohmann::json& id, std::string_view code, std::string_view message) {
  nlohmann::json e{{"class", "ERROR"}, {"code", code}, {"message", message}};
  if (!id.is_null()) e["id"] = id;
  return e;
}

nlohmann::json reply(const Request& r, std::string_view cls, nlohmann::json fields) {
  fields["class"] = cls;
  if (!r.id.is_null()) fields["id"] = r.id;
  return fields;
}

ParsedRequest parse_request(std::string_view line) {
  ParsedRequest out;
  if (auto deep = json_too_deep(line)) {
    out.error = error(nullptr, errc::bad_json, "request " + *deep);
    return out;
  }
  nlohmann::json j = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object()) {
    out.error = error(nullptr, errc::bad_json, "request is not a JSON object");
    return out;
  }
  nlohmann::json id = j.contains("id") ? j["id"] : nlohmann::json();
  if (!id.is_null() && !id.is_number_integer() && !id.is_string()) {
    out.error = error(nullptr, errc::bad_request, "id must be a whole number or a string");
    return out;
  }
  if (!j.contains("class") || !j["class"].is_string()) {
    out.error = error(id, errc::bad_request, "request has no \"class\"");
    return out;
  }
  std::string cls = j["class"].get<std::string>();
  if (cls.empty()) {
    out.error = error(id, errc::bad_request, "\"class\" is empty");
    return out;
  }
  std::transform(cls.begin(), cls.end(), cls.begin(),
                 [](unsigned char c) { return static_cast<char>(std::toupper(c)); });
  // Moved, not copied: a 16 MiB request's 8 million values took seconds to copy and free.
  out.request = Request{std::move(cls), std::move(id), std::move(j)};
  return out;
}

}  // namespace magrig::protocol
