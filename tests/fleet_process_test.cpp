// Three rigs — three magrigd, each with its own simulator — replicating at once to one real
// PostgreSQL; one rig SIGKILLed while its delivery waits inside the server's transaction; the
// unit calibrated on two rigs found by `magrigctl fleet sensor`. Every job once, every reading
// equal to the rig's own store.
#include <gtest/gtest.h>

#include <algorithm>
#include <sstream>

#include <filesystem>
#include <fstream>
#include <map>

#include "api_test_helpers.hpp"
#include "daemon/store.hpp"
#include "fleet/schema.hpp"
#include "postgres_server.hpp"

using namespace magrig;
using namespace magrig::testing;
using nlohmann::json;

namespace {

// A short job: nine attitudes, one session, no operator step.
json quick_spec(int seed) {
  return {{"schedule", {{"count", 9}, {"seed", seed}}},
          {"sessions", {"without_iron"}},
          {"operator_steps", "auto"},
          {"settle_s", 0.05}};
}

struct FleetRig {
  std::string id, dir;
  std::unique_ptr<SimProcess> sim;
  std::unique_ptr<DaemonProcess> daemon;
};

// Polls STATUS (bounded) until the rig's outbox is empty; returns the last `replication`.
json until_delivered(const DaemonProcess& d, std::chrono::seconds limit) {
  auto c = connect(d);
  const auto deadline = std::chrono::steady_clock::now() + limit;
  json r;
  do {
    r = call(*c, {{"class", "STATUS"}})["replication"];
    if (r.value("backlog", -1L) == 0 && r.value("delivered", 0L) > 0) return r;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));  // polling STATUS, bounded
  } while (std::chrono::steady_clock::now() < deadline);
  return r;
}

}  // namespace

TEST(FleetRigs, ThreeReplicateAtOnceOneKilledMidDeliveryEachJobOnce) {
  PostgresServer pg;
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  {  // the schema first, so the lock below is on a table that exists
    auto c = fleet::PgConnection::open({pg.conninfo(), pw, "t", false, 10, 60, {}});
    ASSERT_TRUE(c) << c.error();
    ASSERT_TRUE(fleet::migrate(*c.value()));
  }
  // Rigs a and b calibrate the same unit (the same simulated instrument: its serial), c another.
  std::vector<FleetRig> rigs;
  for (const auto& [id, seed] : {std::pair{"rig-a", "11"}, {"rig-b", "11"}, {"rig-c", "12"}}) {
    FleetRig r;
    r.id = id;
    r.dir = dir.path + "/" + id;
    std::filesystem::create_directories(r.dir);
    r.sim = std::make_unique<SimProcess>(std::vector<std::string>{"--seed", seed});
    json config = sim_daemon_config(*r.sim, r.dir);
    config["rig"] = {{"id", id}};
    config["replication"] = {{"postgresql", {{"conninfo", pg.conninfo()}, {"password_file", pw}}},
                             {"retry_initial_s", 0.1},
                             {"retry_max_s", 0.5}};
    config["logging"] = {{"level", "debug"}};
    r.daemon = std::make_unique<DaemonProcess>(config, r.dir);
    rigs.push_back(std::move(r));
  }

  // Rig c's delivery will wait inside its transaction: the jobs table locked by the test.
  auto blocker = pg.superuser();
  ASSERT_TRUE(blocker->exec("BEGIN; LOCK TABLE jobs IN EXCLUSIVE MODE"));
  std::map<std::string, long> job_of;
  for (size_t i = 0; i < rigs.size(); ++i) {
    auto c = connect(*rigs[i].daemon);
    const json sub = call(*c, {{"class", "SUBMIT"}, {"spec", quick_spec(4)}});
    ASSERT_EQ(sub["class"], "SUBMITTED") << sub.dump();
    job_of[rigs[i].id] = sub["job"];
  }
  for (auto& r : rigs) {
    auto c = connect(*r.daemon);
    const json j = until(*c, job_of[r.id], [](const json& j) {
      return j["state"] == "done" || j["state"] == "failed";
    });
    ASSERT_EQ(j["state"], "done") << r.id << " " << j.dump() << r.daemon->log();
  }
  // Each rig's delivery is inside the server now, waiting for the lock: rig c is killed there.
  ASSERT_TRUE(eventually_rows(pg,
                              "SELECT count(*) FROM pg_stat_activity WHERE wait_event_type = "
                              "'Lock' AND application_name LIKE 'magrigd rig-%'",
                              "3"))
      << pg.log();
  rigs[2].daemon->stop(SIGKILL);
  ASSERT_TRUE(blocker->exec("COMMIT"));
  const json a = until_delivered(*rigs[0].daemon, std::chrono::seconds(60));
  const json b = until_delivered(*rigs[1].daemon, std::chrono::seconds(60));
  EXPECT_EQ(a["backlog"], 0) << a.dump();
  EXPECT_EQ(b["backlog"], 0) << b.dump();
  EXPECT_EQ(pg.scalar("SELECT count(*) FROM jobs WHERE rig_id = 'rig-c'"), "0");
  // Restarted on its store, rig c delivers what it had not: once.
  rigs[2].daemon->start();
  const json c = until_delivered(*rigs[2].daemon, std::chrono::seconds(60));
  EXPECT_EQ(c["backlog"], 0) << c.dump();
  EXPECT_EQ(c["redelivered"], 0) << c.dump();
  EXPECT_EQ(pg.scalar("SELECT count(*) || ' ' || sum(deliveries) FROM jobs"), "3 3");

  // `magrigctl fleet`, as the read-only role.
  const auto reader = write_password_file(dir.path + "/reader", PostgresServer::kReaderPassword);
  const std::string fleet = std::string(MAGRIG_BIN_DIR) + "/magrigctl fleet --conninfo '" +
                            pg.conninfo("fleet_reader") + "' --password-file " + reader;
  const std::string serial = pg.scalar("SELECT serial FROM calibrations WHERE rig_id = 'rig-a'");
  ASSERT_FALSE(serial.empty());
  EXPECT_EQ(pg.scalar("SELECT serial FROM calibrations WHERE rig_id = 'rig-b'"), serial);
  EXPECT_NE(pg.scalar("SELECT serial FROM calibrations WHERE rig_id = 'rig-c'"), serial);
  int rc = -1;
  const json found = json::parse(run_command(fleet + " sensor " + serial + " --json", &rc));
  EXPECT_EQ(rc, 0);
  ASSERT_EQ(found.size(), 2u) << found.dump();
  EXPECT_EQ(found[0]["rig"].get<std::string>() + found[1]["rig"].get<std::string>(),
            found[0]["rig"] == "rig-a" ? "rig-arig-b" : "rig-brig-a");
  for (const auto& f : found) {
    EXPECT_EQ(f["sessions"]["without_iron"]["offset_sd_nT"].size(), 3u) << f.dump();
    EXPECT_GT(f["sessions"]["without_iron"]["offset_sd_nT"][0].get<double>(), 0) << f.dump();
  }
  const std::string text = run_command(fleet + " sensor " + serial, &rc);
  EXPECT_EQ(rc, 0);
  std::printf("$ magrigctl fleet … sensor %s\n%s", serial.c_str(), text.c_str());  // docs/fleet.md
  std::printf("$ magrigctl fleet … jobs\n%s", run_command(fleet + " jobs").c_str());
  EXPECT_NE(text.find("rig-a job 1"), std::string::npos) << text;
  EXPECT_NE(text.find("rig-b job 1"), std::string::npos) << text;
  const json jobs_b = json::parse(run_command(fleet + " jobs --rig rig-b --json", &rc));
  EXPECT_EQ(rc, 0);
  EXPECT_EQ(jobs_b.size(), 1u) << jobs_b.dump();
  const std::string bad = run_command(fleet + " jobs --since yesterday-ish 2>&1", &rc);
  EXPECT_EQ(rc, 1) << bad;
  EXPECT_NE(bad.find("yesterday-ish"), std::string::npos) << bad;

  // Every reading on the server equal to its rig's store.
  for (auto& r : rigs) {
    r.daemon->stop(SIGTERM);
    auto store = daemon::Store::open(r.dir + "/magrigd.db");
    ASSERT_TRUE(store) << store.error();
    const long id = job_of[r.id];
    const auto mine = store.value()->readings(id, 0, 1 << 30);
    ASSERT_GT(mine.size(), 0u);
    auto q = pg.superuser()->exec(
        "SELECT seq, t_s, x_nt, y_nt, z_nt FROM readings WHERE rig_id = $1 AND job_id = $2 "
        "ORDER BY seq",
        {r.id, std::to_string(id)});
    ASSERT_TRUE(q) << q.error();
    ASSERT_EQ(q.value().rows(), static_cast<int>(mine.size())) << r.id;
    for (int i = 0; i < q.value().rows(); ++i) {
      EXPECT_EQ(std::stol(q.value().text(i, 0)), mine[i].rowid);
      EXPECT_EQ(std::stod(q.value().text(i, 1)), mine[i].t);
      for (int k = 0; k < 3; ++k)
        EXPECT_EQ(std::stod(q.value().text(i, 2 + k)), mine[i].field_nT[k]) << r.id << " " << i;
    }
  }
}

namespace {

// A sample's value in Prometheus' text format: the line that starts with `series` (name and
// labels as written); -1 when absent.
double sample(const std::string& text, const std::string& series) {
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);)
    if (line.rfind(series + " ", 0) == 0) return std::stod(line.substr(series.size() + 1));
  return -1;
}

}  // namespace

// Scrapes (node-exporter reading the textfile) while a job runs show its poses rising, each
// scrape a whole file; with PostgreSQL down the finished job waits in the backlog, and is
// delivered once the server is back.
TEST(FleetRigs, MetricsShowPosesRisingAndTheBacklogWhileTheServerIsDown) {
  PostgresServer pg;
  pg.stop();
  TempDir dir;
  const auto pw = write_password_file(dir.path + "/pw", PostgresServer::kRigPassword);
  SimProcess sim;
  json config = sim_daemon_config(sim, dir.path);
  config["rig"] = {{"id", "rig-m"}};
  config["replication"] = {{"postgresql", {{"conninfo", pg.conninfo()}, {"password_file", pw}}},
                           {"retry_initial_s", 0.1},
                           {"retry_max_s", 0.5}};
  const std::string textfile = dir.path + "/magrigd.prom";
  config["metrics"] = {{"textfile", textfile}, {"interval_s", 0.1}};
  DaemonProcess d(config, dir.path);
  // What node-exporter does: read the file whole. It is never half written (renamed over).
  auto scrape = [&] {
    const std::string text = read_text(textfile);
    EXPECT_TRUE(!text.empty() && text.back() == '\n' &&
                text.find("# TYPE magrig_api_clients gauge") != std::string::npos)
        << text;
    return text;
  };
  EXPECT_EQ(sample(scrape(), "magrig_replication_enabled"), 1);

  auto c = connect(d);
  json spec = quick_spec(5);
  spec["schedule"]["count"] = 12;
  const json sub = call(*c, {{"class", "SUBMIT"}, {"spec", spec}});
  ASSERT_EQ(sub["class"], "SUBMITTED") << sub.dump();
  const long id = sub["job"];
  std::vector<double> seen;
  json j;
  for (int k = 0; k < 2000 && (j = job(*c, id))["state"] != "done" && j["state"] != "failed"; ++k) {
    const double poses = sample(scrape(), "magrig_current_job_poses_done");
    if (poses > 0 && (seen.empty() || poses != seen.back())) seen.push_back(poses);
    std::this_thread::sleep_for(std::chrono::milliseconds(50));  // scraping as Prometheus, bounded
  }
  ASSERT_EQ(j["state"], "done") << j.dump() << d.log();
  ASSERT_GE(seen.size(), 3u) << "scrapes saw the pose count at too few values";
  EXPECT_TRUE(std::is_sorted(seen.begin(), seen.end()));
  std::string after;  // the first writing after the job's end (every 0.1 s), bounded
  for (int k = 0; k < 200 && sample(after = scrape(), "magrig_jobs{state=\"done\"}") != 1; ++k)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_EQ(sample(after, "magrig_poses_stored_total"), 12) << after;
  EXPECT_EQ(sample(after, "magrig_readings_stored_total"), j["samples_stored"].get<double>());
  EXPECT_EQ(sample(after, "magrig_jobs{state=\"done\"}"), 1) << after;
  EXPECT_GT(
      sample(after,
             "magrig_fit_residual_rms_nanotesla{job=\"1\",sensor=\"m0\",session=\"without_iron\"}"),
      0)
      << after;
  EXPECT_EQ(sample(after, "magrig_replication_backlog_jobs"), 1) << after;
  EXPECT_EQ(sample(after, "magrig_replication_connected"), 0) << after;
  EXPECT_EQ(sample(after, "magrig_device_connected{device=\"turntable\"}"), 1) << after;
  EXPECT_GT(sample(after, "magrig_api_request_duration_seconds_count{class=\"JOB\"}"), 10) << after;
  EXPECT_EQ(call(*c, {{"class", "STATUS"}})["replication"]["backlog"], 1);

  pg.start();
  ASSERT_TRUE(eventually_rows(pg, "SELECT count(*) FROM jobs", "1"));
  std::string back;
  for (int k = 0; k < 200 && sample(back = scrape(), "magrig_replication_backlog_jobs") != 0; ++k)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));  // bounded
  EXPECT_EQ(sample(back, "magrig_replication_backlog_jobs"), 0) << back;
  EXPECT_EQ(sample(back, "magrig_replication_delivered_total"), 1) << back;
  EXPECT_GT(sample(back, "magrig_replication_last_success_timestamp_seconds"), 1.7e9) << back;
}
