// The fit worker's capacity, without timing: a task held on a future stands for a fit that takes
// as long as it likes, so which posts are refused is decided, not raced (the daemon-level test,
// Hostile.AHeavyFitDoesNotStallTheDaemon, shows the same through the socket).
#include "daemon/worker.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <future>
#include <memory>
#include <thread>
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

// What a task holds is freed on the worker, never on the thread that posted it: the io thread
// posts the freeing of a parsed 16 MiB request, and post() once kept a copy of the task (its
// queue entry was built by copy), freed by whichever of the two threads came last. Under ASan
// with another daemon busy, 3 runs in 10 of Hostile.ASixteenMiBRequest… freed the 8 million
// values on the io thread (1.5 s; "the io loop has not run"). A task copied is a task whose
// state may be freed where it was posted: none is copied, and the state goes on the worker.
struct Held {
  std::shared_ptr<std::atomic<int>> copies = std::make_shared<std::atomic<int>>(0);
  std::shared_ptr<int> state;
  Held(std::shared_ptr<int> s) : state(std::move(s)) {}
  Held(const Held& o) : copies(o.copies), state(o.state) { ++*copies; }
  Held(Held&&) = default;
};

TEST(Worker, APostedTasksStateIsNeverCopiedAndIsFreedOnTheWorker) {
  Worker w(4);
  const auto caller = std::this_thread::get_id();
  for (int how = 0; how < 3; ++how) {  // post, try_post's task, try_post's then
    std::promise<std::thread::id> freed_on;
    auto freed = freed_on.get_future();
    Held held(std::shared_ptr<int>(new int(how), [&](int* p) {
      delete p;
      freed_on.set_value(std::this_thread::get_id());
    }));
    auto copies = held.copies;
    auto task = [held = std::move(held)] { EXPECT_NE(held.state, nullptr); };
    if (how == 0) w.post(std::move(task));
    if (how == 1) ASSERT_TRUE(w.try_post(std::move(task)));
    if (how == 2) ASSERT_TRUE(w.try_post([] {}, std::move(task)));
    const auto where = freed.get();
    EXPECT_EQ(copies->load(), 0) << "posted as " << how;
    EXPECT_NE(where, caller) << "posted as " << how;
  }
}

}  // namespace
}  // namespace magrig::daemon
