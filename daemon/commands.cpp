// The API's commands: one table of {class, control, handler} that dispatch, the access check and
// the unknown-command message all read (docs/api.md lists the same, Commands.* holds them to it).
// The handlers answer at once on the io thread or defer their work to a worker.
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <array>
#include <limits>

#include "daemon/daemon.hpp"
#include "daemon/plan_request.hpp"
#include "daemon/session_time.hpp"

namespace magrig::daemon {

namespace errc = protocol::errc;
using protocol::error;
using protocol::reply;

namespace {

// A job number: a whole number 1 … 2^63 − 1, read without truncation (18446744073709551615 is
// not job −1).
std::optional<long> job_id(const protocol::Request& r) {
  if (!r.body.contains("job")) return std::nullopt;
  const auto& v = r.body["job"];
  if (v.is_number_unsigned()) {
    const auto u = v.get<std::uint64_t>();
    if (u < 1 || u > static_cast<std::uint64_t>(std::numeric_limits<long>::max()))
      return std::nullopt;
    return static_cast<long>(u);
  }
  if (!v.is_number_integer() || v.get<std::int64_t>() < 1) return std::nullopt;
  return static_cast<long>(v.get<std::int64_t>());
}

}  // namespace

std::span<const Daemon::Command> Daemon::commands() {
  // In the order the unknown-command message names them.
  static constexpr std::array<Command, 17> kCommands = {{
      {"VERSION", false, &Daemon::on_version},
      {"STATUS", false, &Daemon::on_status},
      {"SUBMIT", true, &Daemon::on_submit},
      {"JOB", false, &Daemon::on_job_read},
      {"JOBS", false, &Daemon::on_jobs},
      {"WATCH", false, &Daemon::on_watch},
      {"CONFIRM", true, &Daemon::on_confirm},
      {"ABORT", true, &Daemon::on_abort},
      {"RESUME", true, &Daemon::on_resume},
      {"ESTOP", true, &Daemon::on_estop},
      {"RESET", true, &Daemon::on_reset},
      {"FIT", false, &Daemon::on_fit},
      {"PLAN", false, &Daemon::on_plan},
      {"EXPORT", false, &Daemon::on_job_read},
      {"POSES", false, &Daemon::on_job_read},
      {"REPORT", false, &Daemon::on_job_read},
      {"HISTORY", false, &Daemon::on_history},
  }};
  return kCommands;
}

nlohmann::json Daemon::handle(protocol::Request& r, ClientInfo& client) {
  const auto table = commands();
  const auto it =
      std::find_if(table.begin(), table.end(), [&](const Command& c) { return c.cls == r.cls; });
  if (it == table.end()) {
    std::string known;
    for (const auto& c : table) known += (known.empty() ? "" : ", ") + std::string(c.cls);
    return error(r.id, errc::unknown_command, "unknown class \"" + r.cls + "\" (" + known + ")");
  }
  // Whoever reaches a socket may read; only the service's group (or the TCP token) may move
  // the rig or change a job.
  const std::string* token = nullptr;
  if (r.body.contains("token") && r.body["token"].is_string())
    token = r.body["token"].get_ptr<const std::string*>();
  if (auto refusal =
          control_refusal(access_, client.listener, client.peer, r.cls, it->control, token)) {
    spdlog::warn("refused {} from {}: {}", r.cls,
                 client.listener == Listener::tcp ? std::string("tcp")
                                                  : "pid " + std::to_string(client.peer.pid),
                 *refusal);
    return error(r.id, errc::permission_denied, *refusal);
  }
  const auto t0 = std::chrono::steady_clock::now();
  const std::string cls = r.cls;  // the handler may move r away
  nlohmann::json out = (this->*(it->handle))(r, client);
  // A deferred reply is timed where it is sent (defer()).
  if (metrics_ && !out.is_null())
    metrics_->request_answered(
        cls, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return out;
}

nlohmann::json Daemon::on_version(protocol::Request& r, ClientInfo&) {
  return reply(r, "VERSION",
               {{"release", protocol::kRelease},
                {"proto_major", protocol::kProtoMajor},
                {"proto_minor", protocol::kProtoMinor}});
}

nlohmann::json Daemon::on_status(protocol::Request& r, ClientInfo&) {
  protocol::StatusEntry s;
  s.rig = runner_->status();
  s.pid = ::getpid();
  s.uptime_s = system_clock().now_s() - started_;
  s.clients = server_->clients();
  s.fits = fit_worker_->load();          // waiting or running, at most kFitQueue
  s.plans = plan_worker_->load();        // PLAN and planned SUBMITs, kPlanQueue
  s.requests = request_worker_->load();  // SUBMIT, JOB, POSES, EXPORT answered
  s.store_path = config_.store_path;
  s.store_read_only = store_->read_only();
  if (replicator_)
    s.replication = replicator_->status();
  else if (config_.replication.enabled)
    s.replication = {
        {"enabled", false},
        {"reason", "the store is read-only: its outbox cannot be kept, nothing is delivered"}};
  return reply(r, "STATUS", protocol::status_json(s));
}

nlohmann::json Daemon::on_submit(protocol::Request& r, ClientInfo& client) {
  if (!r.body.contains("spec"))
    return error(r.id, errc::bad_request, "SUBMIT needs a \"spec\" object");
  // Expanding a schedule of up to limits.max_attitudes_per_job attitudes is work: off the io
  // thread, with the schedules as they were when it came; one that plans takes seconds, so on
  // the plan worker, where it delays no JOB.
  const bool slow = spec_is_slow(r.body["spec"]);
  const auto req = own(r);
  return defer(
      slow ? *plan_worker_ : *request_worker_, *req, client,
      [this, req, schedules = schedules_]() -> nlohmann::json {
        const auto& r = *req;
        auto spec = parse_job_spec(r.body["spec"], *schedules, config_);
        if (!spec) return error(r.id, errc::invalid_spec, spec.error());
        auto id = runner_->submit(*spec);
        if (!id) return error(r.id, id.error().code, id.error().message);
        // The time model's forecast, from where the table stands now (an adaptive session's
        // for its start: how many poses follow is known when it stops).
        return reply(
            r, "SUBMITTED",
            {{"job", *id},
             {"spec", spec->to_json()},
             {"predicted_time_s",
              predict_job_time(*spec, config_, runner_->last_attitude().value_or(Attitude{}),
                               runner_->delivered_rate_hz())}});
      },
      slow ? "SUBMIT: " + std::to_string(kPlanQueue) +
                 " plans are already waiting or running; try again when one has ended"
           : busy_message(req->cls));
}

// JOB, POSES, EXPORT and REPORT: built from the store on the request worker.
nlohmann::json Daemon::on_job_read(protocol::Request& r, ClientInfo& client) {
  const auto id = job_id(r);
  if (!id)
    return error(r.id, errc::bad_request,
                 r.cls + " needs \"job\": a job number (a whole number ≥ 1)");
  if (r.cls == "JOB" && r.body.contains("poses") && !r.body["poses"].is_boolean())
    return error(r.id, errc::bad_request, "poses: true or false");
  const auto req = own(r);
  return defer(
      *request_worker_, *req, client, [this, req, id = *id] { return job_request(*req, id); },
      busy_message(req->cls));
}

namespace {

// CONFIRM, ABORT and RESUME: a job number, and the runner's answer at once.
template <typename Take>
nlohmann::json job_control(const protocol::Request& r, Take take) {
  const auto id = job_id(r);
  if (!id)
    return error(r.id, errc::bad_request,
                 r.cls + " needs \"job\": a job number (a whole number ≥ 1)");
  const RequestResult e = take(*id);
  return e ? error(r.id, e->code, e->message) : reply(r, "OK", {{"job", *id}});
}

}  // namespace

nlohmann::json Daemon::on_confirm(protocol::Request& r, ClientInfo&) {
  return job_control(r, [this](long id) { return runner_->confirm(id); });
}

nlohmann::json Daemon::on_abort(protocol::Request& r, ClientInfo&) {
  return job_control(r, [this](long id) { return runner_->abort(id); });
}

nlohmann::json Daemon::on_resume(protocol::Request& r, ClientInfo&) {
  return job_control(r, [this](long id) { return runner_->resume(id); });
}

nlohmann::json Daemon::on_jobs(protocol::Request& r, ClientInfo&) {
  auto list = nlohmann::json::array();
  for (const auto& j : store_->jobs()) {
    nlohmann::json e{{"job", j.id},
                     {"state", to_string(j.state)},
                     {"created", j.created},
                     {"updated", j.updated}};
    if (!j.reason.empty()) e["reason"] = j.reason;
    if (auto unsaved = runner_->unsaved_state(j.id)) {
      e["state"] = to_string(unsaved->first);
      e["reason"] = unsaved->second;
    }
    e["schedule_name"] = j.schedule_name;
    list.push_back(e);
  }
  return reply(r, "JOBS", {{"jobs", list}});
}

// HISTORY: every calibration of one unit in the store, by its serial (the instrument's, or the
// spec's `sensors.ID.serial`), across jobs and whichever sensor id it had in each.
nlohmann::json Daemon::on_history(protocol::Request& r, ClientInfo& client) {
  if (!r.body.contains("serial") || !r.body["serial"].is_string() ||
      r.body["serial"].get<std::string>().empty() ||
      r.body["serial"].get<std::string>().size() > 200)
    return error(r.id, errc::bad_request, "HISTORY needs \"serial\": a text of 1–200 characters");
  const auto req = own(r);
  return defer(
      *request_worker_, *req, client,
      [this, req] {
        const std::string serial = req->body["serial"];
        auto list = nlohmann::json::array();
        for (const auto& [job, text] :
             store_->jobs_with_result_holding(nlohmann::json(serial).dump())) {
          const auto result = nlohmann::json::parse(text, nullptr, false);
          for (const auto& one : protocol::sensor_results(result, "m0")) {
            if (one.serial != serial) continue;
            const nlohmann::json& mine = *one.result;
            nlohmann::json e{{"job", job.id},
                             {"sensor", one.sensor},
                             {"state", to_string(job.state)},
                             {"created", job.created},
                             {"updated", job.updated},
                             {"schedule_name", job.schedule_name},
                             {"serial_source", mine.value("serial_source", "")}};
            if (!job.reason.empty()) e["reason"] = job.reason;
            const nlohmann::json sessions = mine.value("sessions", nlohmann::json::object());
            for (const auto& [session, fit] : sessions.items())
              e["sessions"][session] = {
                  {"method", fit.value("method", "")},
                  {"offset_nT", fit.value("offset_nT", nlohmann::json())},
                  {"field_nT", fit.value("field_nT", nlohmann::json())},
                  {"residual_rms_nT", fit.value("residual_rms_nT", nlohmann::json())}};
            if (mine.contains("failed")) e["failed"] = mine["failed"];
            list.push_back(e);
          }
        }
        return reply(*req, "HISTORY", {{"serial", serial}, {"calibrations", list}});
      },
      busy_message(r.cls));
}

nlohmann::json Daemon::on_watch(protocol::Request& r, ClientInfo& client) {
  client.watching = !r.body.contains("enable") || r.body["enable"] == true;
  nlohmann::json body{{"enable", client.watching}};
  if (r.body.contains("job")) {
    // The present first: a watcher that attaches late still sees the pending prompt.
    const auto id = job_id(r);
    if (!id) return error(r.id, errc::bad_request, "WATCH: \"job\" must be a job number");
    auto e = runner_->snapshot_event(*id);
    if (e.is_null()) return error(r.id, errc::not_found, "no job " + std::to_string(*id));
    body["job"] = *id;
    client.follow_ups.push_back(e);
  }
  return reply(r, "WATCH", body);
}

nlohmann::json Daemon::on_estop(protocol::Request& r, ClientInfo&) {
  runner_->estop();
  return reply(r, "OK", {{"estop", "requested"}});
}

nlohmann::json Daemon::on_reset(protocol::Request& r, ClientInfo&) {
  if (auto e = runner_->reset()) return error(r.id, e->code, e->message);
  return reply(r, "OK", {{"reset", "requested"}});
}

nlohmann::json Daemon::on_plan(protocol::Request& r, ClientInfo& client) {
  // Planning is computation of seconds: on the plan worker.
  const auto req = own(r);
  return defer(
      *plan_worker_, *req, client,
      [this, req]() -> nlohmann::json {
        const auto& r = *req;
        auto p = plan_reply(r.body, config_, runner_->delivered_rate_hz());
        return p ? reply(r, "PLAN", *p) : error(r.id, p.error().code, p.error().message);
      },
      "PLAN: " + std::to_string(kPlanQueue) +
          " plans are already waiting or running; try again when one has ended");
}

nlohmann::json Daemon::on_fit(protocol::Request& r, ClientInfo& client) {
  // Checked, converted and fitted on its worker: a FIT of a 16 MiB request holds hundreds of
  // thousands of samples, and the io loop goes on answering everyone meanwhile.
  const auto req = own(r);
  return defer(
      *fit_worker_, *req, client, [this, req] { return fit_request(*req); },
      "FIT: " + std::to_string(kFitQueue) +
          " fits are already waiting or running; try again when one has ended");
}

}  // namespace magrig::daemon
