// Real-time scheduling for threads that libraries create (Aravis's stream thread, the fake
// camera's thread): Linux threads inherit the creating thread's policy and priority, so a scope
// that raises the calling thread's scheduling while the library spawns its thread, and restores it
// afterwards, gives the library's thread the priority. Needs CAP_SYS_NICE (root); without it the
// scope changes nothing and ok() is false.
//
// Thread-compatible; affects only the calling thread (and threads it creates inside the scope).
#pragma once

namespace cfrp::drivers {

class ScopedThreadPriority {
 public:
  // priority 1 … 99 (SCHED_FIFO); 0: do nothing.
  explicit ScopedThreadPriority(int fifo_priority);
  ~ScopedThreadPriority();
  ScopedThreadPriority(const ScopedThreadPriority&) = delete;
  ScopedThreadPriority& operator=(const ScopedThreadPriority&) = delete;
  bool ok() const { return changed_; }

 private:
  bool changed_ = false;
  int old_policy_ = 0;
  int old_priority_ = 0;
};

}  // namespace cfrp::drivers
