// The thread pool that runs the fused kernel's blocks (forward_laplacian.cpp).
//
// Why not an OpenMP parallel region: its end is a barrier that waits for every thread of
// the team, and libgomp's threads spin between regions. When another process holds a core,
// a team thread that the scheduler has not run yet stalls the whole region for up to a
// time slice, and the spinning ones take the cores the others need: measured on the 2-core
// machine, a training run beside one busy process took 9x its time alone
// (benchmarks/README.md, "Under load").
//
// Here the caller works too, and it waits only for blocks that were *claimed*. Each of the
// job's threads owns a contiguous range of blocks and takes them from the front, one at a
// time under a mutex (the same thread gets the same blocks in the forward and the backward,
// whose data are then still in its cache); a thread whose range is done takes blocks from
// the back of the fullest other range. So a worker that starts late, or is descheduled,
// loses its blocks to the others, and the caller, alone on the machine or not, can finish
// the job by itself.
// Between jobs a worker spins for a short while (SPIN_NS, checking one atomic) and then
// sleeps on a condition variable: a sleeping thread takes a wake-up of tens to hundreds of
// microseconds on a virtual machine, as long as a block; longer spinning would only take
// time from other processes. The numbers never depend on
// which thread ran a block: every block writes its own outputs or its own accumulators,
// which the caller reduces in block order.

#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <functional>
#include <mutex>
#include <pthread.h>
#include <thread>
#include <vector>

extern "C" int MKL_Set_Num_Threads_Local(int n);

namespace codesign {

// How long an idle worker (or the caller, waiting for a worker's last block) spins before
// it sleeps; CODESIGN_POOL_SPIN_US overrides it (read once, when the pool is made).
constexpr int64_t SPIN_NS = 2000000;

inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__)
    __asm__ __volatile__("yield");
#endif
}

class BlockPool {
public:
    BlockPool() {
        if (const char* env = std::getenv("CODESIGN_POOL_SPIN_US")) spin_ns_ = (int64_t)(std::atof(env) * 1000);
    }

    // fn(0), …, fn(nb − 1), on the calling thread and up to nthreads − 1 workers.
    void run(int nb, int nthreads, const std::function<void(int)>& fn) {
        std::unique_lock<std::mutex> exclusive(busy_, std::try_to_lock);
        if (nthreads <= 1 || nb <= 1 || !exclusive.owns_lock()) {  // serial (or another caller holds the pool)
            serial(nb, fn);
            return;
        }
        grow(nthreads - 1);
        std::unique_lock<std::mutex> lk(mu_);
        job_ = &fn;
        nb_ = nb;
        done_ = joined_ = 0;
        finished_blocks_.store(0, std::memory_order_relaxed);
        helpers_ = nthreads - 1;
        front_.resize(nthreads);
        back_.resize(nthreads);
        for (int p = 0; p < nthreads; ++p) {
            front_[p] = (int)((int64_t)nb * p / nthreads);
            back_[p] = (int)((int64_t)nb * (p + 1) / nthreads);
        }
        generation_.fetch_add(1, std::memory_order_release);
        wake_.notify_all();
        const int saved = MKL_Set_Num_Threads_Local(1);
        work(lk, 0, fn);
        MKL_Set_Num_Threads_Local(saved);
        if (done_ != nb_) {  // a worker still runs a block: spin a little, then sleep
            lk.unlock();
            spin_until([this] { return finished_blocks_.load(std::memory_order_acquire) == nb_; });
            lk.lock();
            finished_.wait(lk, [this] { return done_ == nb_; });
        }
        job_ = nullptr;
    }

    // After fork() the child has none of the parent's workers: start from an empty pool.
    void forget_workers() {
        new (&workers_) std::vector<std::thread>();  // drop, without their destructors, threads that do not exist here
        new (&mu_) std::mutex();
        new (&busy_) std::mutex();
        new (&wake_) std::condition_variable();
        new (&finished_) std::condition_variable();
        job_ = nullptr;
        nb_ = done_ = joined_ = helpers_ = 0;
        new (&front_) std::vector<int>();
        new (&back_) std::vector<int>();
        finished_blocks_.store(0);
    }

private:
    static void serial(int nb, const std::function<void(int)>& fn) {
        const int saved = MKL_Set_Num_Threads_Local(1);
        for (int i = 0; i < nb; ++i) fn(i);
        MKL_Set_Num_Threads_Local(saved);
    }

    // The next block for thread p (its own range's front, else the back of the fullest
    // other range), or −1 when every block is taken. Called with mu_ held.
    int claim(int p) {
        if (front_[p] < back_[p]) return front_[p]++;
        int best = -1, most = 0;
        for (int q = 0; q < (int)front_.size(); ++q)
            if (back_[q] - front_[q] > most) most = back_[q] - front_[q], best = q;
        return best < 0 ? -1 : --back_[best];
    }

    // Run blocks as thread p until none is left (mu_ held on entry and on return).
    void work(std::unique_lock<std::mutex>& lk, int p, const std::function<void(int)>& fn) {
        for (int i; (i = claim(p)) >= 0;) {
            lk.unlock();
            fn(i);
            lk.lock();
            finished_blocks_.store(++done_, std::memory_order_release);
            if (p != 0 && done_ == nb_) finished_.notify_one();
        }
    }

    void grow(int count) {
        while ((int)workers_.size() < count) {
            std::thread t([this] { loop(); });
            workers_.push_back(std::move(t));
        }
    }

    template <class Done>
    void spin_until(Done done) const {
        const auto end = std::chrono::steady_clock::now() + std::chrono::nanoseconds(spin_ns_);
        for (int i = 0; !done(); ++i) {
            cpu_relax();
            if ((i & 63) == 63 && std::chrono::steady_clock::now() >= end) return;
        }
    }

    void loop() {
        MKL_Set_Num_Threads_Local(1);  // each block's GEMMs are single-threaded
        std::unique_lock<std::mutex> lk(mu_);
        uint64_t seen = generation_.load();
        for (;;) {
            if (generation_.load(std::memory_order_acquire) == seen) {
                lk.unlock();
                spin_until([&] { return generation_.load(std::memory_order_acquire) != seen; });
                lk.lock();
                wake_.wait(lk, [&] { return generation_.load(std::memory_order_acquire) != seen; });
            }
            seen = generation_.load(std::memory_order_acquire);
            if (joined_ >= helpers_ || job_ == nullptr) continue;  // fewer threads asked for, or a job already over
            const int p = ++joined_;
            work(lk, p, *job_);
        }
    }

    std::mutex busy_;  // one job at a time
    std::mutex mu_;
    std::condition_variable wake_, finished_;
    const std::function<void(int)>* job_ = nullptr;
    std::atomic<uint64_t> generation_{0};
    std::atomic<int> finished_blocks_{0};  // done_, readable without the mutex
    int nb_ = 0, done_ = 0, joined_ = 0, helpers_ = 0;
    std::vector<int> front_, back_;  // thread p's unclaimed blocks are [front_[p], back_[p])
    int64_t spin_ns_ = SPIN_NS;
    std::vector<std::thread> workers_;
};

inline BlockPool& pool() {
    static BlockPool* p = [] {
        auto* made = new BlockPool();  // never destroyed: workers may outlive static destructors
        pthread_atfork(nullptr, nullptr, [] { pool().forget_workers(); });
        return made;
    }();
    return *p;
}

}  // namespace codesign
