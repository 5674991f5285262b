// cellsim's Oclgrind plugin: a dynamic instruction histogram that keeps what Oclgrind's own counter drops,
// the width of each instruction's result (vector lanes x lane bytes) and, for loads and stores, the bytes
// and address space. One line per (opcode, lanes, lane bytes, address space) with its count, written to
// $CELLSIM_COUNTS (appended, one block per kernel launch, starting with "kernel NAME").
//
// Built at calibration time by cellsim.cost.counter (g++ against the Debian oclgrind and LLVM 14 headers).
#include <fstream>
#include <map>
#include <mutex>
#include <string>
#include <tuple>

#include "llvm/IR/Instructions.h"
#include "llvm/IR/Function.h"
#include "oclgrind/Context.h"
#include "oclgrind/Kernel.h"
#include "oclgrind/KernelInvocation.h"
#include "oclgrind/Plugin.h"

namespace {

using Key = std::tuple<std::string, unsigned, unsigned, unsigned>;  // opcode, lanes, lane bytes, addrspace

class WidthCounter : public oclgrind::Plugin {
public:
  explicit WidthCounter(const oclgrind::Context* ctx) : oclgrind::Plugin(ctx) {}

  void kernelBegin(const oclgrind::KernelInvocation* inv) override {
    std::lock_guard<std::mutex> g(lock_);
    counts_.clear();
    name_ = inv->getKernel()->getName();
  }

  void instructionExecuted(const oclgrind::WorkItem*, const llvm::Instruction* inst,
                           const oclgrind::TypedValue& result) override {
    std::string op = inst->getOpcodeName();
    unsigned lanes = result.num, bytes = result.size, space = 0;
    if (auto* ld = llvm::dyn_cast<llvm::LoadInst>(inst)) {
      space = ld->getPointerAddressSpace();
    } else if (auto* st = llvm::dyn_cast<llvm::StoreInst>(inst)) {
      space = st->getPointerAddressSpace();
      llvm::Type* t = st->getValueOperand()->getType();
      lanes = 1;
      if (auto* vt = llvm::dyn_cast<llvm::FixedVectorType>(t)) {
        lanes = vt->getNumElements();
        t = vt->getElementType();
      }
      bytes = t->getPrimitiveSizeInBits() / 8;
    } else if (auto* call = llvm::dyn_cast<llvm::CallInst>(inst)) {
      if (const llvm::Function* f = call->getCalledFunction()) op = "call " + f->getName().str();
    }
    std::lock_guard<std::mutex> g(lock_);
    counts_[Key(op, lanes, bytes, space)]++;
  }

  void kernelEnd(const oclgrind::KernelInvocation*) override {
    const char* path = std::getenv("CELLSIM_COUNTS");
    if (!path) return;
    std::lock_guard<std::mutex> g(lock_);
    std::ofstream out(path, std::ios::app);
    out << "kernel " << name_ << "\n";
    for (auto& kv : counts_)
      out << std::get<0>(kv.first) << "\t" << std::get<1>(kv.first) << "\t" << std::get<2>(kv.first)
          << "\t" << std::get<3>(kv.first) << "\t" << kv.second << "\n";
    out << "end\n";
  }

private:
  std::mutex lock_;
  std::map<Key, unsigned long> counts_;
  std::string name_;
};

WidthCounter* plugin = nullptr;
}  // namespace

extern "C" void initializePlugins(oclgrind::Context* ctx) {
  plugin = new WidthCounter(ctx);
  ctx->registerPlugin(plugin);
}

extern "C" void releasePlugins(oclgrind::Context* ctx) {
  ctx->unregisterPlugin(plugin);
  delete plugin;
}
