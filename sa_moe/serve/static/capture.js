// AudioWorklet: hands every render quantum of the microphone (mono) to the page.
class Capture extends AudioWorkletProcessor {
  process(inputs) {
    const ch = inputs[0] && inputs[0][0];
    if (ch) this.port.postMessage(ch.slice(0));
    return true;
  }
}
registerProcessor("sa-moe-capture", Capture);
