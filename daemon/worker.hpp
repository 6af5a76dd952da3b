#pragma once
// Work that must not run on the io thread (a FIT of a client's data): one thread, a bounded queue.
// A full queue is refused at once (the caller answers ERROR busy), so read-only clients cannot
// pile up CPU work, and the io loop — the API, the watchdogs — never waits for a computation.
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace magrig::daemon {

class Worker {
 public:
  explicit Worker(std::size_t capacity) : capacity_(capacity) {
    thread_ = std::thread([this] { loop(); });
  }
  ~Worker() {
    {
      std::lock_guard lock(m_);
      stop_ = true;
    }
    cv_.notify_all();
    thread_.join();
  }
  Worker(const Worker&) = delete;
  Worker& operator=(const Worker&) = delete;

  // Tasks waiting or running (for STATUS).
  std::size_t load() {
    std::lock_guard lock(m_);
    return tasks_.size() + running_;
  }

  // false when `capacity` tasks are already waiting or running. `then` runs on the worker once
  // the task no longer counts against the capacity (where a reply is sent: a client that asks
  // again as soon as it has its reply is not refused for its own finished task).
  // Whatever the capacity: work that must not be done elsewhere (freeing a large request), quick.
  void post(std::function<void()> task) {
    {
      std::lock_guard lock(m_);
      if (stop_) return;
      tasks_.push_back({std::move(task), nullptr});
    }
    cv_.notify_one();
  }

  bool try_post(std::function<void()> task, std::function<void()> then = {}) {
    {
      std::lock_guard lock(m_);
      if (stop_ || tasks_.size() + running_ >= capacity_) return false;
      tasks_.push_back({std::move(task), std::move(then)});
    }
    cv_.notify_one();
    return true;
  }

 private:
  void loop() {
    std::unique_lock lock(m_);
    while (true) {
      cv_.wait(lock, [&] { return stop_ || !tasks_.empty(); });
      if (stop_) return;
      auto task = std::move(tasks_.front());
      tasks_.pop_front();
      running_ = 1;
      lock.unlock();
      task.run();
      lock.lock();
      running_ = 0;
      if (task.then) {
        lock.unlock();
        task.then();
        lock.lock();
      }
    }
  }
  std::size_t capacity_;
  std::mutex m_;
  std::condition_variable cv_;
  // Moved in and out, never copied: a copy left with the caller would free what the task
  // holds on the caller's thread whenever the worker finished first.
  struct Task {
    std::function<void()> run, then;
  };
  std::deque<Task> tasks_;
  std::size_t running_ = 0;
  bool stop_ = false;
  std::thread thread_;
};

}  // namespace magrig::daemon
