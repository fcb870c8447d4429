#include "drivers/thread_priority.h"

#include <pthread.h>
#include <sched.h>

namespace cfrp::drivers {

ScopedThreadPriority::ScopedThreadPriority(int fifo_priority) {
  if (fifo_priority <= 0) return;
  sched_param old{};
  if (pthread_getschedparam(pthread_self(), &old_policy_, &old) != 0) return;
  old_priority_ = old.sched_priority;
  sched_param p{};
  p.sched_priority = fifo_priority;
  changed_ = pthread_setschedparam(pthread_self(), SCHED_FIFO, &p) == 0;
}

ScopedThreadPriority::~ScopedThreadPriority() {
  if (!changed_) return;
  sched_param old{};
  old.sched_priority = old_priority_;
  pthread_setschedparam(pthread_self(), old_policy_, &old);
}

}  // namespace cfrp::drivers
