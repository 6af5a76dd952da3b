// The store's disk fills up during a job (a real filesystem: a small tmpfs in a private mount
// namespace): the job fails naming the store, the daemon keeps serving what is stored, and once
// space is freed the job resumes and finishes with nothing lost.
#include <gtest/gtest.h>
#include <sched.h>
#include <sys/mount.h>
#include <sys/statvfs.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "api_test_helpers.hpp"
#include "daemon/store.hpp"

using namespace magrig::testing;
using nlohmann::json;

namespace {
// A mount namespace of our own (before any thread exists), so what the test mounts vanishes
// with it. False, with the reason, where that is not allowed.
bool private_mounts(std::string* why) {
  if (::unshare(CLONE_NEWNS) == 0 &&
      ::mount("none", "/", nullptr, MS_REC | MS_PRIVATE, nullptr) == 0)
    return true;
  *why = std::string("needs a private mount namespace (root): ") + std::strerror(errno);
  return false;
}

struct Unmount {  // before the directory is removed, after the daemon has gone
  std::string path;
  ~Unmount() { ::umount2(path.c_str(), MNT_DETACH); }
};

// A 1 MiB tmpfs at DIR/store, in a mount namespace of our own; "" with the reason where that is
// not allowed.
std::string small_disk(const std::string& dir, std::string* why) {
  if (!private_mounts(why)) return "";
  const std::string store_dir = dir + "/store";
  std::filesystem::create_directories(store_dir);
  if (::mount("tmpfs", store_dir.c_str(), "tmpfs", 0, "size=1m") != 0) {
    *why = std::string("cannot mount a tmpfs: ") + std::strerror(errno);
    return "";
  }
  return store_dir;
}
}  // namespace

TEST(StoreFaults, DiskFullFailsTheJobNotTheDaemonAndResumeFinishesAfterSpaceIsFreed) {
  TempDir dir;
  std::string why;
  const std::string store_dir = small_disk(dir.path, &why);
  if (store_dir.empty()) GTEST_SKIP() << why;
  Unmount unmount{store_dir};
  SimProcess sim;
  json config = sim_daemon_config(sim, dir.path);
  config["store"]["path"] = store_dir + "/magrigd.db";
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  // Leave a little room: a few poses fit, the rest of the job does not.
  struct statvfs fs {};
  ASSERT_EQ(::statvfs(store_dir.c_str(), &fs), 0);
  const long free_bytes = static_cast<long>(fs.f_bavail * fs.f_bsize);
  const std::string filler = store_dir + "/filler";
  {
    std::ofstream f(filler, std::ios::binary);
    const std::string block(4096, 'x');
    for (long n = 0; n + 4096 <= free_bytes - 48 * 1024; n += 4096) f << block;
  }
  const long id = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}})["job"];
  until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
  call(*c, {{"class", "CONFIRM"}, {"job", id}});
  json j =
      until(*c, id, [](const json& j) { return j["state"] == "failed" || j["state"] == "done"; });
  ASSERT_EQ(j["state"], "failed") << j.dump();
  EXPECT_NE(j.value("reason", "").find("disk is full"), std::string::npos) << j.dump();
  const auto measured = j["poses"].size();
  EXPECT_GE(measured, 1u);
  EXPECT_LT(measured, 18u);
  EXPECT_EQ(j["samples_stored"], long(measured) * 8);
  EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS");  // the daemon is up

  std::filesystem::remove(filler);
  ASSERT_EQ(call(*c, {{"class", "RESUME"}, {"job", id}})["class"], "OK");
  until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
  call(*c, {{"class", "CONFIRM"}, {"job", id}});
  j = until(*c, id, [](const json& j) { return j["state"] == "failed" || j["state"] == "done"; });
  ASSERT_EQ(j["state"], "done") << j.dump();
  EXPECT_EQ(j["poses"].size(), 18u);
  EXPECT_EQ(j["samples_stored"], 18 * 8);
}

TEST(StoreFaults, ReadOnlyStoreServesStoredJobsAndRefusesNewOnesNamingTheStore) {
  if (std::string why; !private_mounts(&why)) GTEST_SKIP() << why;
  TempDir dir;
  const std::string store_dir = dir.path + "/store";
  std::filesystem::create_directories(store_dir);
  SimProcess sim;
  json config = sim_daemon_config(sim, dir.path);
  config["store"]["path"] = store_dir + "/magrigd.db";
  long id = 0;
  {  // one stored job, then a clean stop
    DaemonProcess d(config, dir.path);
    auto c = connect(d);
    id = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}})["job"];
    until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
    call(*c, {{"class", "ABORT"}, {"job", id}});
    until(*c, id, [](const json& j) { return j["state"] == "aborted"; });
  }
  // The store's filesystem becomes read-only (a bind mount remounted ro).
  if (::mount(store_dir.c_str(), store_dir.c_str(), nullptr, MS_BIND, nullptr) != 0 ||
      ::mount(nullptr, store_dir.c_str(), nullptr, MS_REMOUNT | MS_BIND | MS_RDONLY, nullptr) != 0)
    GTEST_SKIP() << "cannot remount read-only: " << std::strerror(errno);
  Unmount unmount{store_dir};
  // Replication configured (to a server that is not there): a read-only store keeps no outbox,
  // and STATUS says so rather than showing a backlog that can never move.
  config["rig"] = {{"id", "rig-ro"}};
  config["replication"] = {{"postgresql", {{"conninfo", "host=/nonexistent dbname=fleet"}}}};
  DaemonProcess d(config, dir.path);
  EXPECT_NE(d.log().find("is read-only"), std::string::npos) << d.log();
  auto c = connect(d);
  const json st = call(*c, {{"class", "STATUS"}});
  EXPECT_EQ(st["store"]["read_only"], true) << st.dump();
  EXPECT_EQ(st["replication"]["enabled"], false) << st.dump();
  EXPECT_EQ(st["replication"].value("reason", ""),
            "the store is read-only: its outbox cannot be kept, nothing is delivered")
      << st.dump();
  EXPECT_EQ(job(*c, id)["state"], "aborted");  // what was stored is served
  const json refused = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}});
  EXPECT_EQ(refused["code"], "store_error") << refused.dump();
  EXPECT_NE(refused.value("message", "").find("is read-only"), std::string::npos) << refused.dump();
  EXPECT_EQ(call(*c, {{"class", "JOBS"}})["jobs"].size(), 1u);
  EXPECT_EQ(call(*c, {{"class", "STATUS"}})["class"], "STATUS");
}

// A store of schema 1 (before several sensors) on a read-only filesystem cannot be migrated: it
// is served as it is, every pose and reading sensor m0's, and the file is left byte for byte.
TEST(StoreFaults, ASchemaOneStoreOnAReadOnlyDiskIsServedUnmigrated) {
  if (std::string why; !private_mounts(&why)) GTEST_SKIP() << why;
  TempDir dir;
  const std::string store_dir = dir.path + "/store";
  std::filesystem::create_directories(store_dir);
  const std::string path = store_dir + "/magrigd.db";
  std::filesystem::copy_file(std::string(MAGRIG_SOURCE_DIR) + "/tests/data/store-schema1.db", path);
  const std::string before = read_text(path);
  if (::mount(store_dir.c_str(), store_dir.c_str(), nullptr, MS_BIND, nullptr) != 0 ||
      ::mount(nullptr, store_dir.c_str(), nullptr, MS_REMOUNT | MS_BIND | MS_RDONLY, nullptr) != 0)
    GTEST_SKIP() << "cannot remount read-only: " << std::strerror(errno);
  Unmount unmount{store_dir};
  {
    auto store = magrig::daemon::Store::open(path);
    ASSERT_TRUE(store) << store.error();
    EXPECT_TRUE((*store)->read_only());
    const auto poses = (*store)->poses(1);
    ASSERT_EQ(poses.size(), 54u);
    for (const auto& p : poses) EXPECT_EQ(p.sensor, "m0");
    long after = 0, served = 0;
    for (auto page = (*store)->readings(1, after, 128); !page.empty();
         page = (*store)->readings(1, after, 128)) {
      served += static_cast<long>(page.size());
      EXPECT_GT(page.front().rowid, after);
      after = page.back().rowid;
    }
    EXPECT_EQ(served, 540);
    EXPECT_EQ((*store)->count_samples(1), 540);
    EXPECT_EQ((*store)->samples(1, poses[0].session, poses[0].phase, poses[0].pose).size(),
              static_cast<size_t>(poses[0].num_samples + poses[0].num_rejected));
    EXPECT_EQ((*store)->job(1)->state, magrig::daemon::JobState::done);
  }
  EXPECT_EQ(read_text(path), before);
}

// The disk fills up completely mid-job, so that not even the job's end state can be written:
// JOB still says `failed` (kept in memory, not the stale `running`), and once space is freed the
// state reaches the store by itself and RESUME finishes the job, without a restart.
TEST(StoreFaults, AStateTheFullDiskCannotTakeIsKeptAndRetried) {
  TempDir dir;
  std::string why;
  const std::string store_dir = small_disk(dir.path, &why);
  if (store_dir.empty()) GTEST_SKIP() << why;
  Unmount unmount{store_dir};
  SimProcess sim;
  json config = sim_daemon_config(sim, dir.path);
  config["store"]["path"] = store_dir + "/magrigd.db";
  DaemonProcess d(config, dir.path);
  auto c = connect(d);
  const long id = call(*c, {{"class", "SUBMIT"}, {"spec", small_spec(false)}})["job"];
  until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
  call(*c, {{"class", "CONFIRM"}, {"job", id}});
  until(*c, id, [](const json& j) { return j["poses"].size() >= 2; });
  // Not one byte left.
  const std::string filler = store_dir + "/filler";
  {
    std::ofstream f(filler, std::ios::binary);
    const std::string block(4096, 'x');
    while (f.write(block.data(), static_cast<std::streamsize>(block.size()))) {
    }
  }
  {
    std::ofstream f(filler + "2", std::ios::binary);  // the last partial block
    while (f.put('x')) {
    }
  }
  json j = until(*c, id, [](const json& j) { return j["state"] == "failed"; });
  ASSERT_EQ(j["state"], "failed") << j.dump();
  EXPECT_NE(j.value("reason", "").find("not yet in the store"), std::string::npos) << j.dump();
  EXPECT_EQ(call(*c, {{"class", "JOBS"}})["jobs"][0]["state"], "failed");
  std::filesystem::remove(filler);
  std::filesystem::remove(filler + "2");
  EXPECT_TRUE(d.wait_for_log("its state failed is stored now", std::chrono::seconds(10)))
      << d.log();
  ASSERT_EQ(call(*c, {{"class", "RESUME"}, {"job", id}})["class"], "OK");
  until(*c, id, [](const json& j) { return j["state"] == "awaiting_operator"; });
  call(*c, {{"class", "CONFIRM"}, {"job", id}});
  j = until(*c, id, [](const json& j) { return j["state"] == "failed" || j["state"] == "done"; });
  ASSERT_EQ(j["state"], "done") << j.dump();
  EXPECT_EQ(j["poses"].size(), 18u);
  EXPECT_EQ(j["samples_stored"], 18 * 8);
}
