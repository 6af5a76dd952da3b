// The fit worker's capacity, without timing: a task held on a future stands for a fit that takes
// as long as it likes, so which posts are refused is decided, not raced (the daemon-level test,
// Hostile.AHeavyFitDoesNotStallTheDaemon, shows the same through the socket).
#include "daemon/worker.hpp"

#include <gtest/gtest.h>

#include <future>
#include <vector>

namespace magrig::daemon {
namespace {

TEST(Worker, RefusesWhenCapacityTasksWaitOrRunAndRunsThemInOrder) {
  Worker w(2);
  std::promise<void> release;
  std::future<void> released = release.get_future();
  std::vector<int> ran;  // only the worker writes it; read after second_done, no lock needed
  std::promise<void> second_done;
  ASSERT_TRUE(w.try_post([&] {
    released.wait();
    ran.push_back(1);
  }));
  ASSERT_TRUE(w.try_post([&] { ran.push_back(2); }, [&] { second_done.set_value(); }));
  EXPECT_EQ(w.load(), 2u);
  EXPECT_FALSE(w.try_post([&] { ran.push_back(3); }));
  release.set_value();
  second_done.get_future().wait();
  EXPECT_EQ(ran, (std::vector<int>{1, 2}));
}

// `then` runs once its task no longer counts: a client that asks again from its reply is not
// refused for its own finished task, even at capacity one.
TEST(Worker, ThenRunsAfterTheTaskNoLongerCounts) {
  Worker w(1);
  std::promise<bool> again;
  std::promise<void> second_ran;
  ASSERT_TRUE(
      w.try_post([] {}, [&] { again.set_value(w.try_post([&] { second_ran.set_value(); })); }));
  EXPECT_TRUE(again.get_future().get());
  second_ran.get_future().wait();
}

// post() is for work that must be done there whatever the load (freeing a parsed 16 MiB request
// off the io thread): taken at capacity, run after what waits, in order.
TEST(Worker, PostTakesWorkAtCapacityAndRunsItInOrder) {
  Worker w(1);
  std::promise<void> release;
  std::future<void> released = release.get_future();
  std::vector<int> ran;
  std::promise<void> posted_ran;
  ASSERT_TRUE(w.try_post([&] {
    released.wait();
    ran.push_back(1);
  }));
  EXPECT_FALSE(w.try_post([] {}));
  w.post([&] {
    ran.push_back(2);
    posted_ran.set_value();
  });
  release.set_value();
  posted_ran.get_future().wait();
  EXPECT_EQ(ran, (std::vector<int>{1, 2}));
}

}  // namespace
}  // namespace magrig::daemon
