#pragma once
// What the end-to-end tests share: requests with a timeout, connecting, polling a job until a
// state, the usual rig (simulator + daemon + client), and a short job spec.
#include <gtest/gtest.h>

#include <chrono>
#include <memory>
#include <thread>

#include "cli/api_client.hpp"
#include "daemon_process.hpp"
#include "sim_process.hpp"

namespace magrig::testing {

using cli::ApiClient;
using nlohmann::json;

inline constexpr auto kTimeout = std::chrono::seconds(10);

inline json call(ApiClient& c, json request) {
  std::string io;
  auto r = c.request(std::move(request), kTimeout, &io);
  EXPECT_FALSE(r.is_null()) << io;
  return r;
}

inline std::unique_ptr<ApiClient> connect(const DaemonProcess& d) {
  auto c = std::make_unique<ApiClient>();
  auto e = c->connect(d.socket(), kTimeout);
  EXPECT_FALSE(e) << *e;
  return c;
}

inline json job(ApiClient& c, long id) {
  return call(c, {{"class", "JOB"}, {"job", id}});
}

// The usual set-up: a simulator, a daemon configured for it in a fresh directory, a client.
struct Rig {
  TempDir dir;
  SimProcess sim;
  DaemonProcess daemon;
  std::unique_ptr<ApiClient> client;
  Rig()
      : daemon(magrig::testing::sim_daemon_config(sim, dir.path), dir.path),
        client(connect(daemon)) {}
};

// Polls the job (bounded) until the predicate holds; returns the last JOB reply.
template <typename Pred>
json until(ApiClient& c, long id, Pred pred,
           std::chrono::seconds limit = std::chrono::seconds(120)) {
  const auto deadline = std::chrono::steady_clock::now() + limit;
  json j = job(c, id);
  while (!pred(j) && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(
        std::chrono::milliseconds(100));  // polling an observable state, bounded
    j = job(c, id);
  }
  return j;
}

inline bool waiting_for(const json& j, const std::string& what) {
  return j["state"] == "awaiting_operator" && j.value("reason", "").find(what) != std::string::npos;
}

// A short job: 14 well-spread attitudes (5 degrees of freedom left for the noise), 4 validation
// attitudes.
inline json small_spec(bool both_sessions = true) {
  json spec{{"schedule", {{"count", 14}, {"seed", 3}}},
            {"validation", json::array({{{"yaw_deg", 20}, {"pitch_deg", 10}},
                                        {{"yaw_deg", 140}, {"pitch_deg", -30}, {"roll_deg", 20}},
                                        {{"yaw_deg", 250}, {"pitch_deg", 40}, {"roll_deg", -10}},
                                        {{"yaw_deg", 300}, {"roll_deg", 45}}})},
            {"settle_s", 0.1}};
  if (!both_sessions) spec["sessions"] = {"without_iron"};
  return spec;
}

}  // namespace magrig::testing
