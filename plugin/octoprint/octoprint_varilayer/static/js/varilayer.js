/*
 * Varilayer: a notification when an upload could not be regraded (the file
 * was stored unchanged). The server sends it as a plugin message.
 */
$(function () {
    function VarilayerViewModel() {
        var self = this;
        self.onDataUpdaterPluginMessage = function (plugin, data) {
            if (plugin !== "varilayer" || !data || data.type !== "regrade_failed") {
                return;
            }
            new PNotify({
                title: "Varilayer: " + _.escape(data.file) + " not regraded",
                text: "Stored unchanged. " + _.escape(data.reason),
                type: "error",
                hide: false
            });
        };
    }
    OCTOPRINT_VIEWMODELS.push({
        construct: VarilayerViewModel,
        dependencies: []
    });
});
