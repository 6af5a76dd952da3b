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

  // false when `capacity` tasks are already waiting or running.
  bool try_post(std::function<void()> task) {
    {
      std::lock_guard lock(m_);
      if (stop_ || tasks_.size() + running_ >= capacity_) return false;
      tasks_.push_back(std::move(task));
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
      task();
      lock.lock();
      running_ = 0;
    }
  }
  std::size_t capacity_;
  std::mutex m_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> tasks_;
  std::size_t running_ = 0;
  bool stop_ = false;
  std::thread thread_;
};

}  // namespace magrig::daemon
